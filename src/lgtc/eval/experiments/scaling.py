"""Scaling against the centralized expert (paper Fig. 5, SPEC §7).

The policy trained at ``N = 10, M = 4`` runs deterministically (Gaussian mean) with the same
weights as ``N`` varies at fixed ``M`` and as ``M`` varies at fixed ``N``; the expert
(``lgtc.control.expert.Expert``) runs on the same seeded episodes. Each task is the training
task's ``EnvConfig`` with only ``n_agents`` / ``n_consumers`` replaced. The expert must stay
exact: the env's 'exact' Eq. QP solver is used and the fraction of (episode, step) pairs whose
assignment was proven optimal is recorded (``assign_optimal_fraction``; 1.0 expected).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tyro.conf import Positional

from lgtc.control.expert import Expert
from lgtc.control.rollout import batch_seeds
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.experiments.common import Policy, load_networks, mean_std, read_json, write_json
from lgtc.eval.policy import NetPolicy

EXPERIMENT = "scaling"
METRICS = ("return_per_agent", "demand_satisfied", "collisions")


def evaluate(env_cfg: EnvConfig, policy: Policy, trials: int, seed: int, batch_size: int) -> dict:
    """``trials`` episodes of ``policy`` (``batch_size`` at a time, batch ``k`` seeded
    ``seed + k`` as in ``run_episodes``, so every method sees the same scenes).

    Returns the mean and std over episodes of ``return_per_agent`` (summed over steps, mean
    over agents), ``demand_satisfied`` (at the last step) and ``collisions``, the per-episode
    lists, ``assign_optimal_fraction`` (over the reset and every step of every episode) and
    ``wall_s``.
    """
    per: dict[str, list[float]] = {k: [] for k in METRICS}
    optimal, checks = 0, 0
    t0 = time.perf_counter()
    with torch.no_grad():
        for env_seed, b in batch_seeds(seed, trials, batch_size):
            env = ResourceEnv(env_cfg, batch_size=b, seed=env_seed)
            obs = env.reset(seed=env_seed)
            optimal, checks = optimal + int(env.assign_optimal.sum()), checks + b
            ret = torch.zeros(b, env_cfg.n_agents, dtype=torch.float64)
            coll = torch.zeros(b, dtype=torch.float64)
            info: dict = {}
            for _ in range(env_cfg.max_steps):
                obs, reward, _, _, info = env.step(policy(env, obs))
                ret += reward.double()
                coll += info["collisions"].double()
                optimal += int(info["assign_optimal"].sum())
                checks += b
            per["return_per_agent"] += ret.mean(-1).tolist()
            per["demand_satisfied"] += info["demand_satisfied"].double().tolist()
            per["collisions"] += coll.tolist()
    out: dict = {}
    for k, v in per.items():
        out[k], out[f"{k}_std"] = mean_std(v)
    out["assign_optimal_fraction"] = optimal / max(checks, 1)
    out["episodes"] = trials
    out["wall_s"] = time.perf_counter() - t0
    out["per_episode"] = per
    return out


def _sizes(name: str, values: tuple[int, ...]) -> tuple[int, ...]:
    vals = tuple(values)
    if not vals or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in vals):
        raise ValueError(f"{name}={values!r} is invalid: accepted values are integers >= 1")
    return vals


def run_scaling(
    checkpoint: str,
    agents: tuple[int, ...] = (5, 10, 20, 30, 40, 50),
    consumers: tuple[int, ...] = (2, 4, 6, 8, 10),
    trials: int = 10,
    seed: int = 0,
    batch_size: int = 10,
    fixed_agents: int | None = None,
    fixed_consumers: int | None = None,
    expert: bool = True,
    verbose: bool = True,
) -> dict:
    """Run the two sweeps and return the results dict (see ``scaling_command``)."""
    agents, consumers = _sizes("agents", agents), _sizes("consumers", consumers)
    for name, v in (("trials", trials), ("batch_size", batch_size)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name}={v!r} is invalid: accepted values are integers >= 1")
    nets = load_networks(checkpoint)
    base = nets.cfg.env
    fixed_agents = base.n_agents if fixed_agents is None else fixed_agents
    fixed_consumers = base.n_consumers if fixed_consumers is None else fixed_consumers
    sweeps = {
        "agents": [(n, fixed_consumers) for n in agents],
        "consumers": [(fixed_agents, m) for m in consumers],
    }
    t0 = time.perf_counter()
    results: dict = {}
    for sweep, sizes in sweeps.items():
        rows: dict[str, list[dict]] = {nets.label: [], **({"expert": []} if expert else {})}
        for n, m in sizes:
            try:
                env_cfg = replace(base, n_agents=n, n_consumers=m)
            except ValueError as e:
                raise ValueError(f"{sweep} sweep at n_agents={n}, n_consumers={m}: {e}") from e
            methods: dict[str, Policy] = {
                nets.label: NetPolicy(nets.policy, squash=nets.cfg.tanh_squash)
            }
            if expert:
                methods["expert"] = Expert(env_cfg)
            for name, pol in methods.items():
                r = evaluate(env_cfg, pol, trials, seed, batch_size)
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
            "values": list(agents if sweep == "agents" else consumers),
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
        "seed": seed,
        "trials": trials,
        "sweeps": results,
        "assign_optimal_fraction_min": min(exact) if exact else None,
        "wall_s": time.perf_counter() - t0,
    }


def scaling_command(
    checkpoint: Positional[str],
    agents: tuple[int, ...] = (5, 10, 20, 30, 40, 50),
    consumers: tuple[int, ...] = (2, 4, 6, 8, 10),
    trials: int = 10,
    seed: int = 0,
    batch_size: int = 10,
    fixed_agents: int | None = None,
    fixed_consumers: int | None = None,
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
        agents: values of N for the first sweep (M fixed at ``fixed_consumers``).
        consumers: values of M for the second sweep (N fixed at ``fixed_agents``).
        trials: episodes per size and method.
        seed: seed of the episodes (batch k uses seed + k).
        batch_size: environments stepped together.
        fixed_agents: N of the M sweep (default: the training task's, 10 in the paper).
        fixed_consumers: M of the N sweep (default: the training task's, 4 in the paper).
        out: output folder.
    """
    res = run_scaling(
        checkpoint, agents, consumers, trials, seed, batch_size, fixed_agents, fixed_consumers
    )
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
