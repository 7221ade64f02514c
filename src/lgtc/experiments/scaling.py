"""Scaling against the centralized expert (paper Fig. 5, docs/semantics.md §7).

The policy trained at ``N = 10, M = 4`` runs deterministically (Gaussian mean) with the same
weights as ``N`` varies at fixed ``M`` and as ``M`` varies at fixed ``N``; the expert
(``lgtc.control.expert.Expert``) runs on the same seeded episodes. Each task is the training
task's ``EnvConfig`` with only ``n_agents`` / ``n_consumers`` replaced. The expert must stay
exact: the env's 'exact' Eq. QP solver is used and the fraction of (episode, step) pairs whose
assignment was proven optimal is recorded (``assign_optimal_fraction``; 1.0 expected).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from tyro.conf import Positional

from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, Policy, ResourceEnv
from lgtc.eval.policy import load_networks
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.common import read_json, write_json
from lgtc.validation import is_int, requirer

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
    """Also run the centralized expert at every size."""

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


def evaluate(env_cfg: EnvConfig, policy: Policy, trials: int, seed: int, batch_size: int) -> dict:
    """``trials`` episodes of ``policy`` (``run_episodes``: batch ``k`` seeded ``seed + k``, so
    every method sees the same scenes): its metrics, and ``assign_optimal_fraction``, the
    fraction of (episode, reset or step) pairs whose Eq. QP assignment was proven optimal."""
    count = {"optimal": 0, "checks": 0}

    def on_reset(env: ResourceEnv) -> None:
        count["optimal"] += int(env.assign_optimal.sum())
        count["checks"] += env.B

    def on_step(s: Step) -> None:
        count["optimal"] += int(s.info["assign_optimal"].sum())
        count["checks"] += s.env.B

    out = run_episodes(
        env_cfg, policy, trials, seed, batch_size, on_reset=on_reset, on_step=on_step
    )
    out["assign_optimal_fraction"] = count["optimal"] / max(count["checks"], 1)
    return out


def run_scaling(checkpoint: str, args: ScalingArgs = ScalingArgs(), verbose: bool = True) -> dict:
    """Run the two sweeps and return the results dict (see ``scaling_command``)."""
    nets = load_networks(checkpoint)
    base = nets.cfg.env
    fixed_agents = base.n_agents if args.fixed_agents is None else args.fixed_agents
    fixed_consumers = base.n_consumers if args.fixed_consumers is None else args.fixed_consumers
    sweeps = {
        "agents": [(n, fixed_consumers) for n in args.agents],
        "consumers": [(fixed_agents, m) for m in args.consumers],
    }
    t0 = time.perf_counter()
    results: dict = {}
    for sweep, sizes in sweeps.items():
        rows: dict[str, list[dict]] = {nets.label: [], **({"expert": []} if args.expert else {})}
        for n, m in sizes:
            try:
                env_cfg = replace(base, n_agents=n, n_consumers=m)
            except ValueError as e:
                raise ValueError(f"{sweep} sweep at n_agents={n}, n_consumers={m}: {e}") from e
            methods: dict[str, Policy] = {nets.label: nets.net_policy()}
            if args.expert:
                methods["expert"] = Expert(env_cfg)
            for name, pol in methods.items():
                r = evaluate(env_cfg, pol, args.trials, args.seed, args.batch_size)
                rows[name].append({"n_agents": n, "n_consumers": m, **r})
                if verbose:
                    print(
                        f"[scaling] {sweep:>9} N={n:<3} M={m:<3} {name:<10} return/agent "
                        f"{r['return_per_agent']:7.3f} ± {r['return_per_agent_std']:.3f}  "
                        f"demand {r['demand_satisfied']:.3f}  optimal "
                        f"{r['assign_optimal_fraction']:.3f}  ({r['wall_s']:.1f} s)",
                        flush=True,
                    )
        results[sweep] = {
            "x": "n_agents" if sweep == "agents" else "n_consumers",
            "values": list(args.agents if sweep == "agents" else args.consumers),
            "fixed": {"n_consumers": fixed_consumers}
            if sweep == "agents"
            else {"n_agents": fixed_agents},
            "methods": rows,
        }
    exact = [
        r["assign_optimal_fraction"]
        for s in results.values()
        for rows in s["methods"].values()
        for r in rows
    ]
    return {
        "experiment": EXPERIMENT,
        "checkpoint": nets.path,
        "method": nets.label,
        "train_task": {"n_agents": base.n_agents, "n_consumers": base.n_consumers},
        "max_steps": base.max_steps,
        "assign_solver": base.assign_solver,
        "seed": args.seed,
        "trials": args.trials,
        "sweeps": results,
        "assign_optimal_fraction_min": min(exact) if exact else None,
        "wall_s": time.perf_counter() - t0,
    }


def scaling_command(
    checkpoint: Positional[str],
    args: Annotated[ScalingArgs, tyro.conf.arg(name="")] = ScalingArgs(),
    out: str = "docs/results/scaling",
) -> Path:
    """Paper Fig. 5: the checkpoint's policy (deterministic) against the centralized expert as
    N varies (M fixed, 4) and as M varies (N fixed, 10), ``trials`` episodes each on the same
    seeds. The fixed sizes default to the training task's (N = 10, M = 4 in the paper).

    Writes ``out/results.json`` (mean and std of return per agent, demand satisfied and
    collisions per size and method; the fraction of proven-optimal assignments) and the
    figures ``out/scaling_return.png``, ``out/scaling_demand.png``. Returns the JSON path.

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
    JSON's folder): return per agent vs N and vs M (``scaling_return.png``), and demand
    satisfied likewise (``scaling_demand.png``); mean lines with a ±1 std band."""
    from lgtc.eval.plots import plt, save_figure

    data = read_json(results, EXPERIMENT)
    folder = Path(out) if out is not None else Path(results).parent
    files = []
    for metric, fname, ylabel in (
        ("return_per_agent", "scaling_return.png", "episode return per agent"),
        ("demand_satisfied", "scaling_demand.png", "demand satisfied"),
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
                ax.fill_between(x, y - e, y + e, color=col, alpha=0.2)
            fixed = ", ".join(f"{'M' if k == 'n_consumers' else 'N'} = {v}" for k, v in s["fixed"].items())  # fmt: skip
            xl = "number of agents N" if sweep == "agents" else "number of consumers M"
            ax.set(xlabel=xl, ylabel=ylabel, title=f"{ylabel} vs {xl.split()[-1]} ({fixed})")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle(f"{data['method']} vs expert, {data['trials']} trials per size", fontsize=10)
        files.append(save_figure(fig, folder / fname))
    return files
