"""Scaling against the centralized expert (paper Fig. 5, docs/semantics.md §7).

The policy trained at ``N = 10, M = 4`` runs deterministically (Gaussian mean) with the same
weights as ``N`` varies at fixed ``M`` and as ``M`` varies at fixed ``N``; the expert
(``lgtc.control.expert.Expert``) runs on the same seeded episodes. Each task is the training
task's ``EnvConfig`` with only ``n_agents`` / ``n_consumers`` replaced. By default the expert
stays exact: the env's 'exact' Eq. QP solver is used and the fraction of (episode, step) pairs
whose assignment was proven optimal is recorded (``assign_optimal_fraction``; 1.0 expected).

Large teams (docs/design.md, "Swarm scale"; the defaults above are unchanged):
``consumers_per_agent`` makes the
N sweep's M grow with N (0.25: M = N / 4), ``assign_solver='auto'`` keeps the exact solver up
to ``EnvConfig.assign_exact_max_agents`` agents and the bounded one above it, and every row
then says how far from proven optimal its assignments were (``assign_optimal_fraction``,
``assign_gap_mean``, ``assign_gap_max``: the solver's proven relative gap, 0 where exact);
``expert_max_agents`` leaves the expert out above a size (its joint CBF-QP costs about 0.2 s
a tick at N = 100 and 30 s at N = 300, one core), ``cbf_max_agents`` the filtered rows (an
arena too crowded for any filter), ``heuristic`` adds the greedy baseline
(``lgtc.control.heuristic``) at every size, the consensus auction (docs/auction.md) runs at
every size unless ``auction`` is off, ``cbf`` adds each method through the decentralized CBF
filter, ``steps`` shortens the episodes and ``device``
puts the environments and the network on a GPU.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import tyro
from tyro.conf import Positional

from lgtc.control.auction_policy import AuctionPolicy
from lgtc.control.expert import Expert
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, Policy, ResourceEnv
from lgtc.env.config import ASSIGN_SOLVERS
from lgtc.env.graph import pairwise_dist
from lgtc.eval.commands import with_cbf
from lgtc.eval.policy import Networks, load_networks
from lgtc.eval.rollout import run_episodes
from lgtc.experiments.common import read_json, write_json
from lgtc.experiments.report import fixed_label
from lgtc.validation import (
    DEVICE_VALUES,
    is_device_name,
    is_int,
    is_number,
    requirer,
    resolve_device,
)

EXPERIMENT = "scaling"
METRICS = ("return_per_agent", "demand_satisfied", "collisions")
_require = requirer("ScalingArgs")


@dataclass(frozen=True)
class ScalingArgs:
    """The two sweeps of the scaling experiment."""

    agents: tuple[int, ...] = (5, 10, 20, 30, 40, 50)
    """Values of N for the first sweep (M fixed at ``fixed_consumers``)."""
    consumers: tuple[int, ...] = (2, 4, 6, 8, 10)
    """Values of M for the second sweep (N fixed at ``fixed_agents``)."""
    trials: int = 10
    """Episodes per size and method."""
    seed: int = 0
    """Seed of the episodes (batch k uses seed + k)."""
    batch_size: int = 10
    """Environments stepped together."""
    fixed_agents: int | None = None
    """N of the M sweep (default: the training task's, 10 in the paper)."""
    fixed_consumers: int | None = None
    """M of the N sweep (default: the training task's, 4 in the paper)."""
    expert: bool = True
    """Also run the centralized expert (at every size up to ``expert_max_agents``)."""
    consumers_per_agent: float | None = None
    """M of the N sweep as a share of N: ``M = max(1, floor(N * consumers_per_agent))`` (0.25:
    M = N / 4, a swarm's sweep); None: M fixed at ``fixed_consumers`` (paper)."""
    assign_solver: str | None = None
    """Eq. QP's solver at every size: 'exact', 'scip', 'bounded' or 'auto' ('exact' up to
    ``EnvConfig.assign_exact_max_agents`` active agents, 'bounded' with its proven gap above:
    large teams); None: the training task's ('exact' in the paper; it grows exponentially
    with N). Each row records the fraction of proven-optimal assignments and the gaps."""
    expert_max_agents: int | None = None
    """Run the expert only at N up to this (its joint CBF-QP grows fast with N: about 0.2 s a
    tick at N = 100, 30 s at N = 300); the sizes it skips are listed in the sweep's
    ``skipped``. None: at every size."""
    heuristic: bool = False
    """Also run the greedy nearest-demand heuristic (``lgtc.control.heuristic``) at every
    size."""
    auction: bool = True
    """Also run the decentralized consensus auction (``lgtc.control.auction_policy``,
    docs/auction.md) at every size (no size limit: it needs no central solver)."""
    cbf: bool = False
    """Also run every method through the decentralized CBF filter, as a robot runs it
    (``lgtc.control.cbf.SafePolicy``): a ``<method>+cbf`` row beside each."""
    cbf_max_agents: int | None = None
    """Run the filtered rows (``cbf``) only at N up to this; the sizes they skip are listed in
    the sweep's ``skipped``. Past about 380 agents at the filter's distance 0.11 (a hexagonal
    packing of the arena [-1, 1]^2) no filter can keep a team apart: nearly every agent's QP
    is infeasible and the exact enumeration's fallback costs seconds a step
    (docs/results.md, "Large teams"). None: at every size."""
    steps: int | None = None
    """Steps of each episode (its first ``steps``; at most the task's ``max_steps``); None: the
    whole episode."""
    device: str = "cpu"
    """Where the environments and the network run: 'cpu', 'cuda', 'cuda:k' or 'auto' (cuda
    when available); the Eq. QP solver and the expert's QPs run on the CPU."""

    def __post_init__(self) -> None:
        for name in ("agents", "consumers"):
            v = getattr(self, name)
            _require(
                isinstance(v, tuple) and len(v) > 0 and all(is_int(x) and x >= 1 for x in v),
                name,
                "non-empty tuples of integers >= 1",
                v,
            )
        for name in ("trials", "batch_size"):
            v = getattr(self, name)
            _require(is_int(v) and v >= 1, name, "integers >= 1", v)
        c = self.consumers_per_agent
        _require(
            c is None or (is_number(c) and 0 < c <= 1),
            "consumers_per_agent",
            "None or a number in (0, 1] (0.25: M = N / 4)",
            c,
        )
        _require(
            self.assign_solver is None or self.assign_solver in ASSIGN_SOLVERS,
            "assign_solver",
            f"None or one of {ASSIGN_SOLVERS}",
            self.assign_solver,
        )
        for name in ("expert_max_agents", "cbf_max_agents", "steps"):
            v = getattr(self, name)
            _require(v is None or (is_int(v) and v >= 1), name, "None or an integer >= 1", v)
        _require(is_device_name(self.device), "device", DEVICE_VALUES, self.device)

    def n_consumers(self, n_agents: int, fixed: int) -> int:
        """M of the N sweep at ``n_agents`` (``fixed``: the fixed M of the paper's sweep)."""
        c = self.consumers_per_agent
        return fixed if c is None else max(1, math.floor(n_agents * c + 1e-9))


def evaluate(
    env_cfg: EnvConfig,
    policy: Policy,
    trials: int,
    seed: int,
    batch_size: int,
    *,
    steps: int | None = None,
    device: str = "cpu",
) -> dict:
    """``trials`` episodes of ``policy`` (``run_episodes``: batch ``k`` seeded ``seed + k``, so
    every method sees the same scenes; ``steps``: their first steps): its metrics, and how
    far from proven optimal the env's Eq. QP assignments were:

    - ``assign_optimal_fraction``: the fraction of (episode, reset or step) pairs whose
      assignment was proven optimal;
    - ``assign_gap_reset_mean`` / ``_max``: at the episodes' starts, the solver's proven
      relative gap ``(objective - lower bound) / max(1, |objective|)`` (0 where proven
      optimal; the 'bounded' solver's bound has ``assign_time_limit`` there);
    - ``assign_gap_abs_mean`` / ``_max``: over every reset and step, the absolute gap
      ``ResourceEnv.assign_gap`` (Eq. QP's units; a mid-episode reassignment's bound has only
      ``assign_event_time_limit``, so these are larger than the reset's).
    """
    from lgtc.assign.problem import batch_objective

    n = {"optimal": 0, "checks": 0, "abs": 0.0, "abs_max": 0.0, "resets": 0, "rel": 0.0,
         "rel_max": 0.0}  # fmt: skip

    def see(env: ResourceEnv, optimal: torch.Tensor) -> None:
        n["optimal"] += int(optimal.sum())
        n["checks"] += env.B
        n["abs"] += float(env.assign_gap.sum())
        n["abs_max"] = max(n["abs_max"], float(env.assign_gap.max()))

    def on_reset(env: ResourceEnv) -> None:
        see(env, env.assign_optimal)
        req = env.requirement().clamp_min(env.cfg.assign_demand_floor)  # what Eq. QP solved
        obj = batch_objective(*(t.detach().cpu().double().numpy() for t in (
            env.supply, req, pairwise_dist(env.pos, env.consumer_pos))),
            env.assignment.cpu().numpy())  # fmt: skip
        rel = env.assign_gap.cpu().numpy() / np.maximum(1.0, np.abs(obj))
        n["resets"] += env.B
        n["rel"] += float(rel.sum())
        n["rel_max"] = max(n["rel_max"], float(rel.max()))

    out = run_episodes(
        env_cfg, policy, trials, seed, batch_size, steps=steps, device=device,
        on_reset=on_reset, on_step=lambda s: see(s.env, s.info["assign_optimal"]),
    )  # fmt: skip
    out["assign_optimal_fraction"] = n["optimal"] / max(n["checks"], 1)
    out["assign_gap_reset_mean"] = n["rel"] / max(n["resets"], 1)
    out["assign_gap_reset_max"] = n["rel_max"]
    out["assign_gap_abs_mean"] = n["abs"] / max(n["checks"], 1)
    out["assign_gap_abs_max"] = n["abs_max"]
    return out


def _methods(nets: Networks, env_cfg: EnvConfig, args: ScalingArgs, dev) -> dict[str, Policy]:
    """The methods run at one size: the policy (on ``dev``), the expert where it is asked and
    ``expert_max_agents`` allows it, the heuristic and the auction where asked; with ``cbf``
    each beside its filtered run."""
    methods: dict[str, Policy] = {nets.label: nets.net_policy()}
    cap = args.expert_max_agents
    if args.expert and (cap is None or env_cfg.n_agents <= cap):
        methods["expert"] = Expert(env_cfg)
    if args.heuristic:
        methods["heuristic"] = NearestDemandHeuristic(env_cfg)
    if args.auction:
        methods["auction"] = AuctionPolicy(env_cfg)
    return with_cbf(methods, env_cfg) if args.cbf and _filtered(args, env_cfg) else methods


def _filtered(args: ScalingArgs, env_cfg: EnvConfig) -> bool:
    """Whether the filtered rows run at this size (``cbf_max_agents``)."""
    return args.cbf_max_agents is None or env_cfg.n_agents <= args.cbf_max_agents


def _say(sweep: str, n: int, m: int, name: str, r: dict) -> None:
    print(
        f"[scaling] {sweep:>9} N={n:<3} M={m:<3} {name:<14} return/agent "
        f"{r['return_per_agent']:7.3f} ± {r['return_per_agent_std']:.3f}  "
        f"demand {r['demand_satisfied']:.3f}  collisions {r['collisions']:.1f}  optimal {r['assign_optimal_fraction']:.3f}  "
        f"gap at reset {100 * r['assign_gap_reset_mean']:.2f} %  ({r['wall_s']:.1f} s)",
        flush=True,
    )


def run_scaling(checkpoint: str, args: ScalingArgs = ScalingArgs(), verbose: bool = True) -> dict:
    """Run the two sweeps and return the results dict (see ``scaling_command``)."""
    dev = resolve_device(args.device)
    nets = load_networks(checkpoint)
    nets.policy.to(dev)
    base = nets.cfg.env
    if args.assign_solver is not None:
        base = replace(base, assign_solver=args.assign_solver)
    fixed_agents = base.n_agents if args.fixed_agents is None else args.fixed_agents
    fixed_consumers = base.n_consumers if args.fixed_consumers is None else args.fixed_consumers
    sweeps = {
        "agents": [(n, args.n_consumers(n, fixed_consumers)) for n in args.agents],
        "consumers": [(fixed_agents, m) for m in args.consumers],
    }
    fixed = {
        "agents": {"n_consumers": fixed_consumers}
        if args.consumers_per_agent is None
        else {"consumers_per_agent": args.consumers_per_agent},
        "consumers": {"n_agents": fixed_agents},
    }
    t0 = time.perf_counter()
    results: dict = {}
    for sweep, sizes in sweeps.items():
        rows: dict[str, list[dict]] = {nets.label: [], **({"expert": []} if args.expert else {})}
        skipped: dict[str, list[int]] = {}
        for n, m in sizes:
            try:
                env_cfg = replace(base, n_agents=n, n_consumers=m)
            except ValueError as e:
                raise ValueError(f"{sweep} sweep at n_agents={n}, n_consumers={m}: {e}") from e
            methods = _methods(nets, env_cfg, args, dev)
            size = n if sweep == "agents" else m
            if args.expert and "expert" not in methods:
                skipped.setdefault("expert", []).append(size)
            if args.cbf and not _filtered(args, env_cfg):
                for k in methods:
                    skipped.setdefault(f"{k}+cbf", []).append(size)
            for name, pol in methods.items():
                r = evaluate(env_cfg, pol, args.trials, args.seed, args.batch_size,
                             steps=args.steps, device=dev)  # fmt: skip
                rows.setdefault(name, []).append({"n_agents": n, "n_consumers": m, **r})
                if verbose:
                    _say(sweep, n, m, name, r)
        results[sweep] = {
            "x": "n_agents" if sweep == "agents" else "n_consumers",
            "values": list(args.agents if sweep == "agents" else args.consumers),
            "fixed": fixed[sweep],
            "methods": rows,
            **({"skipped": skipped} if skipped else {}),
        }
    return _summary(nets, base, args, results, time.perf_counter() - t0)


def _summary(
    nets: Networks, base: EnvConfig, args: ScalingArgs, results: dict, wall: float
) -> dict:
    """The results dict: the run's settings, the sweeps, the worst assignment figures."""
    every = [r for s in results.values() for rows in s["methods"].values() for r in rows]
    train = nets.cfg.env
    return {
        "experiment": EXPERIMENT,
        "checkpoint": nets.path,
        "method": nets.label,
        "train_task": {"n_agents": train.n_agents, "n_consumers": train.n_consumers},
        "max_steps": base.max_steps,
        "assign_solver": base.assign_solver,
        "seed": args.seed,
        "trials": args.trials,
        "consumers_per_agent": args.consumers_per_agent,
        "expert_max_agents": args.expert_max_agents,
        "heuristic": args.heuristic,
        "auction": args.auction,
        "cbf": args.cbf,
        "cbf_max_agents": args.cbf_max_agents,
        "episode_steps": base.max_steps if args.steps is None else args.steps,
        "device": args.device,
        "sweeps": results,
        "assign_optimal_fraction_min": min(r["assign_optimal_fraction"] for r in every),
        "assign_gap_reset_max": max(r["assign_gap_reset_max"] for r in every),
        "wall_s": wall,
    }


def scaling_command(
    checkpoint: Positional[str],
    args: Annotated[ScalingArgs, tyro.conf.arg(name="")] = ScalingArgs(),
    out: str = "docs/results/scaling",
) -> Path:
    """Paper Fig. 5: the checkpoint's policy (deterministic) against the centralized expert as
    N varies (M fixed, 4) and as M varies (N fixed, 10), ``trials`` episodes each on the same
    seeds. The fixed sizes default to the training task's (N = 10, M = 4 in the paper).

    Large teams (up to N = 1,000): ``--consumers-per-agent 0.25`` (M = N / 4),
    ``--assign-solver auto`` (bounded Eq. QP above the exact solver's limit, its gap recorded),
    ``--expert-max-agents 100``, ``--heuristic``, ``--cbf --cbf-max-agents 300``, ``--steps``,
    ``--device auto``.

    Writes ``out/results.json`` (mean and std of return per agent, demand satisfied and
    collisions per size and method; the fraction of proven-optimal assignments and the
    solver's gaps) and the figures ``out/scaling_return.png``, ``out/scaling_demand.png``,
    ``out/scaling_collisions.png``.
    Returns the JSON path.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        args: the sweeps.
        out: output folder.
    """
    res = run_scaling(checkpoint, args)
    path = write_json(Path(out) / "results.json", res)
    plot_scaling(path)
    print(f"[scaling] wrote {path} ({res['wall_s']:.0f} s)")
    return path


def plot_scaling(results: str | Path, out: str | Path | None = None) -> list[Path]:
    """Redraw the scaling figures from ``results.json`` alone (into ``out``, default: the
    JSON's folder): return per agent vs N and vs M (``scaling_return.png``), demand
    satisfied (``scaling_demand.png``) and colliding pair-steps (``scaling_collisions.png``,
    log-log on a swarm's sweep) likewise; mean lines with a ±1 std band."""
    from lgtc.eval.plots import plt, save_figure

    data = read_json(results, EXPERIMENT)
    folder = Path(out) if out is not None else Path(results).parent
    files = []
    for metric, fname, ylabel in (
        ("return_per_agent", "scaling_return.png", "episode return per agent"),
        ("demand_satisfied", "scaling_demand.png", "demand satisfied"),
        ("collisions", "scaling_collisions.png", "colliding pair-steps per episode"),
    ):
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for ax, sweep in zip(axes, ("agents", "consumers")):
            s = data["sweeps"].get(sweep)
            if not s:
                ax.set_visible(False)
                continue
            for k, (name, rows) in enumerate(s["methods"].items()):
                x = np.array([r[s["x"]] for r in rows], dtype=float)
                y = np.array([np.nan if r[metric] is None else r[metric] for r in rows])
                e = np.array([np.nan if r[f"{metric}_std"] is None else r[f"{metric}_std"] for r in rows])  # fmt: skip
                col = "black" if name == "expert" else plt.cm.tab10.colors[k % 10]
                ax.plot(x, y, "o-", color=col, label=name, lw=2)
                lo = np.maximum(y - e, 0.0) if metric == "collisions" else y - e  # counts
                ax.fill_between(x, lo, y + e, color=col, alpha=0.2)
            fixed = fixed_label(s["fixed"])
            xl = "number of agents N" if sweep == "agents" else "number of consumers M"
            ax.set(xlabel=xl, ylabel=ylabel, title=f"{ylabel} vs {xl.split()[-1]} ({fixed})")
            if max(s["values"]) > 20 * min(s["values"]):  # a swarm's sweep: 10 .. 1000
                ax.set_xscale("log")
                if metric == "collisions":  # log-log, with 0 (every filtered row) on the axis
                    ax.set_yscale("symlog", linthresh=1.0)
                    ax.set_ylim(bottom=0.0)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        others = sorted(
            {n for s in data["sweeps"].values() for n in s["methods"]} - {data["method"]}
        )
        vs = f" vs {', '.join(others)}" if others else ""
        fig.suptitle(f"{data['method']}{vs}, {data['trials']} trials per size", fontsize=10)
        files.append(save_figure(fig, folder / fname))
    return files
