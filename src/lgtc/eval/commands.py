"""The ``lgtc eval``, ``lgtc render``, ``lgtc expert`` and ``lgtc demo`` commands."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch
from tyro.conf import Positional

from lgtc.checkpoint import RECOMMENDED, atomic_write_text
from lgtc.configio import to_dict
from lgtc.env import EnvConfig, Policy
from lgtc.eval.policy import NetPolicy, policy_from_checkpoint
from lgtc.eval.rollout import run_episodes
from lgtc.threads import set_threads
from lgtc.validation import resolve_device


def _task(cfg: EnvConfig, n_agents: int | None, n_consumers: int | None) -> EnvConfig:
    kw = {}
    if n_agents is not None:
        kw["n_agents"] = n_agents
    if n_consumers is not None:
        kw["n_consumers"] = n_consumers
    return replace(cfg, **kw) if kw else cfg


def env_differences(trained: EnvConfig, evaluated: EnvConfig) -> list[str]:
    """``field: trained -> evaluated`` for every field of the task that differs."""
    a, b = to_dict(trained), to_dict(evaluated)
    return [f"{k}: {a[k]!r} -> {b[k]!r}" for k in a if a[k] != b[k]]


def warn_if_other_task(trained: EnvConfig, evaluated: EnvConfig, what: str) -> list[str]:
    """Print one warning line (stderr) when ``evaluated`` is not the task the checkpoint was
    trained on; returns the differences."""
    diff = env_differences(trained, evaluated)
    if diff:
        print(
            f"lgtc: warning: {what} on another task than the checkpoint was trained on "
            f"({'; '.join(diff)})",
            file=sys.stderr,
            flush=True,
        )
    return diff


def compare(
    env_cfg: EnvConfig,
    policies: dict[str, Policy],
    episodes: int,
    seed: int,
    batch_size: int,
    device: str | torch.device = "cpu",
) -> dict[str, dict]:
    """Every policy on the same seeded episodes; metrics per policy (see ``run_episodes``)."""
    return {
        name: run_episodes(env_cfg, pol, episodes, seed, batch_size, device=device)
        for name, pol in policies.items()
    }


def _print_table(results: dict[str, dict]) -> None:
    """One row per method: return per agent, demand satisfied, colliding pair-steps per
    episode (``collisions``: pairs closer than ``collision_eps``, summed over the steps)."""
    print(f"{'method':<16} {'return/agent':>18} {'demand satisfied':>18} {'collisions':>12}")
    for name, r in results.items():  # a space before every column, whatever the widths
        ret = f"{r['return_per_agent']:.3f} ± {r['return_per_agent_std']:.3f}"
        dem = f"{r['demand_satisfied']:.3f} ± {r['demand_satisfied_std']:.3f}"
        print(f"{name:<16} {ret:>18} {dem:>18} {r['collisions']:>12.2f}")


def _baselines(env_cfg: EnvConfig, avoid: bool = True) -> dict[str, Policy]:
    """The references of every comparison: the centralized expert, the greedy heuristic and
    the decentralized consensus auction (docs/auction.md)."""
    from lgtc.control.auction_policy import AuctionPolicy
    from lgtc.control.expert import Expert
    from lgtc.control.heuristic import NearestDemandHeuristic

    return {
        "expert": Expert(env_cfg, avoid=avoid),
        "heuristic": NearestDemandHeuristic(env_cfg),
        "auction": AuctionPolicy(env_cfg),
    }


#: The suffix of a method's row run through the decentralized CBF filter.
CBF_SUFFIX = "+cbf"


def with_cbf(policies: dict[str, Policy], env_cfg: EnvConfig) -> dict[str, Policy]:
    """Every policy, and beside it the same policy through the decentralized CBF filter
    (``lgtc.control.cbf.SafePolicy``, each agent filtering its command with its neighbours'
    positions, as a robot runs it) under the name ``<name>+cbf``."""
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy

    out: dict[str, Policy] = {}
    for name, pol in policies.items():
        out[name] = pol
        out[name + CBF_SUFFIX] = SafePolicy(pol, CBFFilter(CBFConfig.from_env(env_cfg)))
    return out


def eval_command(
    checkpoint: Positional[str] = RECOMMENDED,
    episodes: int = 100,
    seed: int = 12345,
    batch_size: int = 25,
    n_agents: int | None = None,
    n_consumers: int | None = None,
    baselines: bool = True,
    output: str | None = None,
    device: str = "cpu",
    assign_solver: str | None = None,
    events: bool = True,
    cbf: bool = False,
) -> dict[str, dict]:
    """Evaluate a checkpoint (deterministic policy) against the expert, the heuristic and the
    consensus auction (docs/auction.md) on the same seeded episodes: mean return per agent,
    demand satisfied, colliding pair-steps per episode.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory;
            default: the recommended policy (docs/results/checkpoints/default).
        episodes: number of evaluation episodes.
        seed: seed of the evaluation episodes (the same for every method).
        batch_size: environments stepped together.
        n_agents: evaluate at another N (same weights); default: the training task's.
        n_consumers: evaluate at another M; default: the training task's.
        baselines: also run the expert, the heuristic and the auction.
        output: optional JSON file for the results.
        device: 'cpu', 'cuda' or 'auto' (cuda when available): the environments and the
            network; the Eq. QP solver and the expert's QPs run on the CPU.
        assign_solver: Eq. QP's solver for the evaluation ('exact', 'scip', 'bounded',
            'auto'); default: the training task's ('auto' for large teams: 'exact' grows
            exponentially with N).
        events: False: evaluate on the training task without its mid-episode events
            (``EnvConfig.event_kinds = ()``: the default task of a run trained with events).
        cbf: also run every method (the checkpoint's policy and every baseline) through the
            decentralized CBF filter, as a robot runs it: a ``<method>+cbf`` row beside each.
    """
    dev = resolve_device(device)
    policy, cfg = policy_from_checkpoint(checkpoint)
    policy.net.to(dev)
    env_cfg = _task(cfg.env, n_agents, n_consumers)
    if assign_solver is not None:
        env_cfg = replace(env_cfg, assign_solver=assign_solver)  # validated by EnvConfig
    if not events:
        env_cfg = replace(env_cfg, event_kinds=())
    warn_if_other_task(cfg.env, env_cfg, "evaluating")
    policies = {cfg.algo: policy}
    if baselines:
        policies.update(_baselines(env_cfg))
    if cbf:
        policies = with_cbf(policies, env_cfg)
    res = compare(env_cfg, policies, episodes, seed, batch_size, dev)
    _print_table(res)
    if output:
        atomic_write_text(output, json.dumps(res, indent=1))
    return res


def render_command(
    checkpoint: Positional[str],
    output: str = "episode.gif",
    seed: int = 0,
    n_agents: int | None = None,
    n_consumers: int | None = None,
    progress: bool = True,
) -> str:
    """Write an animation (GIF or MP4, by suffix; MP4 needs the ``lgtc[mp4]`` extra) of one
    episode of a checkpoint's policy, with a progress bar for the episode and the frames."""
    from lgtc.eval.animation import record_episode

    policy, cfg = policy_from_checkpoint(checkpoint)
    env_cfg = _task(cfg.env, n_agents, n_consumers)
    warn_if_other_task(cfg.env, env_cfg, "rendering")
    record_episode(env_cfg, policy, seed, output, progress=progress)
    print(f"wrote {output}")
    return output


_ROWS = (
    ("return / agent", "return_per_agent"),
    ("demand satisfied", "demand_satisfied"),
    ("collisions / episode", "collisions"),
)


def expert_command(
    n_agents: int = 10,
    n_consumers: int = 4,
    episodes: int = 100,
    seed: int = 0,
    batch_size: int = 25,
    avoid: bool = True,
    animation: str | None = None,
) -> dict:
    """Evaluate the centralized expert, the greedy heuristic and the consensus auction on the
    same episodes.

    Runs the policies on the default task (with the given team sizes) for ``episodes``
    episodes, seeded identically, and prints the mean (and std over episodes) of the return
    per agent, the demand satisfied and the collisions per episode of each.

    Args:
        n_agents: N, number of agents.
        n_consumers: M, number of consumers (N >= M).
        episodes: Number of evaluation episodes per policy.
        seed: Seed of the first batch of episodes (batch k uses seed + k).
        batch_size: Episodes simulated in parallel.
        avoid: Centralized collision avoidance (joint CBF-QP) in the expert.
        animation: If set, a .gif or .mp4 path: an animation of the expert's first episode.

    Returns:
        ``{"expert": metrics, "heuristic": metrics, "auction": metrics, "config": {...}}`` with
        the metrics dicts
        of ``lgtc.eval.rollout.run_episodes`` (without the per-episode lists).
    """
    env_cfg = EnvConfig(n_agents=n_agents, n_consumers=n_consumers)
    policies = _baselines(env_cfg, avoid)
    results: dict = compare(env_cfg, policies, episodes, seed, batch_size)
    for m in results.values():
        m.pop("per_episode")
    print(
        f"N={n_agents} M={n_consumers}, {episodes} episodes of {env_cfg.max_steps} steps, "
        f"seed {seed}, avoidance {'on' if avoid else 'off'}"
    )
    print(f"{'':22s}" + "".join(f"{name:>22s}" for name in results))
    for label, key in _ROWS:
        cells = [f"{r[key]:10.4f} ± {r[key + '_std']:<8.4f}" for r in results.values()]
        print(f"{label:22s}" + "".join(f"{c:>22s}" for c in cells))
    print(f"{'wall time (s)':22s}" + "".join(f"{r['wall_s']:>22.1f}" for r in results.values()))
    if animation is not None:
        from lgtc.eval.animation import record_episode

        rec = record_episode(env_cfg, policies["expert"], seed=seed, path=animation)
        print(
            f"animation: {rec.path} ({rec.frames} frames, demand satisfied "
            f"{rec.demand_satisfied:.3f})"
        )
        results["animation"] = str(rec.path)
    results["config"] = {
        "n_agents": n_agents, "n_consumers": n_consumers, "episodes": episodes, "seed": seed,
        "batch_size": batch_size, "avoid": avoid,
    }  # fmt: skip
    return results


def demo_command(
    out: str = "out",
    minutes: float = 15.0,
    total_steps: int | None = None,
    recipe: str = "default",
    episodes: int = 50,
    seed: int = 0,
    threads: int = 1,
) -> Path:
    """Train a recipe (``lgtc.algos.presets``; ``default``, the recommended one: the IPPO
    network taught by the centralized expert on episodes with one team or demand event each,
    docs/experiments/recipes.md) within a CPU budget, evaluate it against the expert, the
    heuristic and the consensus auction (docs/auction.md) on the same episodes of the default
    task (N=10, M=4, 2 kinds per consumer; without the training events), and write the
    learning curve, a bar chart of demand satisfied, an animation and the figures as JSON into
    one new folder under ``out``.

    Args:
        out: parent folder; the demo writes ``out/demo-<time>/``.
        minutes: wall-clock training budget (training stops after the iteration crossing it).
        total_steps: training budget in environment transitions (whichever comes first;
            default: the recipe's, 921,600 steps for 'default' and 'lgtc', about 13 minutes
            of one core).
        recipe: the preset trained: 'default' (the recommended recipe), 'lgtc' (the same
            with the paper's LGTC-IPPO network) or 'paper' (the paper's network and Table I).
        episodes: evaluation episodes per method.
        seed: training seed.
        threads: torch threads (1: on small shared machines more threads stall, see
            docs/design.md).
    """
    from lgtc.algos.presets import preset
    from lgtc.algos.runner import train
    from lgtc.eval.animation import record_episode
    from lgtc.eval.plots import bar_chart, learning_curve

    base = preset(recipe)  # a bad name fails before anything is written
    set_threads(threads)
    folder = Path(out) / time.strftime("demo-%Y%m%d-%H%M%S")
    folder.mkdir(parents=True, exist_ok=False)
    steps = base.run.total_steps if total_steps is None else total_steps
    cfg = replace(
        base, run_dir=str(folder / "run"), seed=seed, max_minutes=minutes, threads=threads,
        run=replace(base.run, total_steps=steps),
    )  # fmt: skip
    print(
        f"[demo] training {cfg.spec.label} ({recipe!r} recipe) for up to {minutes} min / {steps} steps "
        f"-> {folder / 'run'}"
    )
    t0 = time.perf_counter()
    tr = train(cfg)
    train_min = (time.perf_counter() - t0) / 60
    print(
        f"[demo] trained {tr.env_steps} steps in {train_min:.1f} min; evaluating on {episodes} episodes"
    )
    policy, task = NetPolicy(tr.policy), replace(cfg.env, event_kinds=())  # the default task
    res = compare(task, {cfg.algo: policy, **_baselines(task)}, episodes, 10_000 + seed, 25)
    _print_table(res)
    learning_curve({cfg.spec.label: folder / "run" / "progress.csv"}, folder / "learning_curve.png",
                   reference={k: res[k]["demand_satisfied"] for k in ("expert", "heuristic", "auction")})  # fmt: skip
    bar_chart({k: v["demand_satisfied"] for k, v in res.items()}, {k: v["demand_satisfied_std"] for k, v in res.items()},
              folder / "demand_satisfied.png", title=f"Default task, {episodes} episodes")  # fmt: skip
    record_episode(task, NetPolicy(tr.policy), 10_000 + seed, folder / "episode.gif")
    summary = {"train_minutes": train_min, "env_steps": tr.env_steps, "results": res}
    atomic_write_text(folder / "results.json", json.dumps(summary, indent=1))
    print(
        f"[demo] wrote {folder}: learning_curve.png, demand_satisfied.png, episode.gif, results.json, run/"
    )
    return folder
