"""Command-line entry points of ``lgtc.control`` (wired into ``lgtc.cli`` with tyro)."""

from __future__ import annotations

from lgtc.control.expert import Expert
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.control.rollout import run_episodes
from lgtc.env.config import EnvConfig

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
    """Evaluate the centralized expert and the greedy heuristic on the same episodes.

    Runs both policies on the default task (with the given team sizes) for ``episodes``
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
        ``{"expert": metrics, "heuristic": metrics, "config": {...}}`` with the metrics dicts
        of ``lgtc.control.rollout.run_episodes`` (without the per-episode lists).
    """
    env_cfg = EnvConfig(n_agents=n_agents, n_consumers=n_consumers)
    expert = Expert(env_cfg, avoid=avoid)
    results = {}
    for name, policy in (("expert", expert), ("heuristic", NearestDemandHeuristic(env_cfg))):
        m = run_episodes(env_cfg, policy, episodes=episodes, seed=seed, batch_size=batch_size)
        m.pop("per_episode")
        results[name] = m
    print(
        f"N={n_agents} M={n_consumers}, {episodes} episodes of {env_cfg.max_steps} steps, "
        f"seed {seed}, avoidance {'on' if avoid else 'off'}"
    )
    print(f"{'':22s}{'expert':>22s}{'heuristic':>22s}")
    for label, key in _ROWS:
        cells = [f"{r[key]:10.4f} ± {r[key + '_std']:<8.4f}" for r in results.values()]
        print(f"{label:22s}" + "".join(f"{c:>22s}" for c in cells))
    print(f"{'wall time (s)':22s}" + "".join(f"{r['wall_s']:>22.1f}" for r in results.values()))
    if animation is not None:
        results["animation"] = _animate(env_cfg, expert, seed, animation)
    results["config"] = {
        "n_agents": n_agents,
        "n_consumers": n_consumers,
        "episodes": episodes,
        "seed": seed,
        "batch_size": batch_size,
        "avoid": avoid,
    }
    return results


def _animate(env_cfg: EnvConfig, expert: Expert, seed: int, path: str) -> str:
    try:
        from lgtc.eval.render import record_episode
    except ImportError as e:  # pragma: no cover - depends on lgtc.eval being installed
        raise NotImplementedError(
            "animation needs lgtc.eval.render.record_episode, which is not available: "
            f"{e}; run without --animation"
        ) from e
    rec = record_episode(env_cfg, expert, seed=seed, path=path)
    print(
        f"animation: {rec.path} ({rec.frames} frames, demand satisfied {rec.demand_satisfied:.3f})"
    )
    return str(rec.path)
