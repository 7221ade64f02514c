"""Reward and state clustering (paper Fig. 3, docs/semantics.md §7: agents' rewards cluster
with the groups they form).

One seeded episode of the training task with the deterministic policy; the value network runs
alongside it on the same observations (its LGTC state is what the paper plots). At the end:

- *groups*: the consumer each agent serves, i.e. the nearest consumer to its final position
  (the one it is at when inside an area); ``k`` = number of distinct served consumers;
- *reward clusters*: each agent's reward averaged over the last ``reward_window`` steps,
  split in ``k`` groups at the widest gaps (``cluster_1d_gaps``);
- *state clusters*: the final value-network states, ``k`` groups by average-linkage on the
  cosine distance (``cluster_cosine``); the same for the policy network's state;
- ARI (``adjusted_rand_index``) of each clustering against the groups (and, for reference,
  against the env's Eq. QP assignment); ``*_state_spread`` is the largest cosine distance
  between two agents' final states (near 0: the states have not separated into clusters, and
  the state ARI only reflects noise).

Networks without a state (the 'ippo' variant) get no state plot and no state ARI: the JSON
says so in ``state_note``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from tyro.conf import Positional

from lgtc.eval.metrics import (
    adjusted_rand_index,
    cluster_1d_gaps,
    cluster_cosine,
    cosine_distance,
    normalized_projection,
    ones_direction,
    principal_direction,
)
from lgtc.eval.policy import load_networks
from lgtc.experiments.common import (
    PolicyStateView,
    StateTracker,
    Tracker,
    nan_array,
    read_json,
    record,
    snapshot_to_dict,
    write_json,
)
from lgtc.validation import is_int, requirer

EXPERIMENT = "clustering"
NO_STATE = "the {algo} networks carry no LGTC state (state_features = 0): state plot skipped"


def _groups(pos: np.ndarray, cpos: np.ndarray, active: np.ndarray) -> list[int]:
    """Nearest consumer of each agent (-1 for disabled agents)."""
    d = np.linalg.norm(pos[:, None, :] - cpos[None, :, :], axis=-1)
    return np.where(active, d.argmin(-1), -1).tolist()


_require = requirer("ClusteringArgs")


@dataclass(frozen=True)
class ClusteringArgs:
    """The clustering episode."""

    seed: int = 0
    """Seed of the episode."""
    n_agents: int | None = None
    """N of the episode (default: the training task's)."""
    n_consumers: int | None = None
    """M of the episode (default: the training task's)."""
    reward_window: int = 20
    """Steps at the end of the episode over which each agent's reward is averaged (20 steps
    = 1 s at 20 Hz; at most the episode's length)."""

    def __post_init__(self) -> None:
        _require(is_int(self.seed), "seed", "integers", self.seed)
        _require(
            is_int(self.reward_window) and self.reward_window >= 1,
            "reward_window",
            "integers >= 1",
            self.reward_window,
        )


def run_clustering(checkpoint: str, args: ClusteringArgs = ClusteringArgs()) -> dict:
    """Run the episode and return the results dict (see ``clustering_command``)."""
    nets = load_networks(checkpoint)
    sizes = (("n_agents", args.n_agents), ("n_consumers", args.n_consumers))
    kw = {k: v for k, v in sizes if v is not None}
    env_cfg = replace(nets.cfg.env, **kw) if kw else nets.cfg.env
    reward_window = min(args.reward_window, env_cfg.max_steps)  # a short episode: all of it
    seed = args.seed
    policy = nets.net_policy()
    trackers: dict[str, Tracker] = {}
    if nets.has_state and nets.value is not None:
        trackers["value"] = StateTracker(nets.value)
    if nets.has_state:
        trackers["policy"] = PolicyStateView(policy)
    T = env_cfg.max_steps
    tr = record(env_cfg, policy, T, seed, trackers=trackers, snapshot_steps=(0, T))

    cpos = tr.consumer_pos
    active = tr.active[-1]
    groups = _groups(tr.pos[-1], cpos, active)
    k = len({g for g in groups if g >= 0})
    rewards = tr.reward[-reward_window:].mean(0)
    reward_clusters = cluster_1d_gaps(rewards.tolist(), k)
    assign = tr.assignment[-1].tolist()
    out: dict = {
        "experiment": EXPERIMENT,
        "checkpoint": nets.path,
        "method": nets.label,
        "seed": seed,
        "n_agents": env_cfg.n_agents,
        "n_consumers": env_cfg.n_consumers,
        "dt": env_cfg.dt,
        "steps": T,
        "reward_window": reward_window,
        "consumer_pos": cpos,
        "consumer_radius": tr.consumer_radius,
        "demand0": tr.demand0,
        "final_pos": tr.pos[-1],
        "active": active,
        "groups": groups,
        "n_groups": k,
        "assignment": assign,
        "rewards": rewards,
        "returns": tr.reward.sum(0),
        "reward_trajectory": tr.reward,
        "reward_clusters": reward_clusters,
        "ari_reward": adjusted_rand_index(reward_clusters, groups),
        "ari_reward_vs_assignment": adjusted_rand_index(reward_clusters, assign),
        "demand_satisfied": float(tr.demand_satisfied[-1]),
        "snapshot_end": snapshot_to_dict(tr.snapshots[T]),
        "state_note": None,
    }
    if not nets.has_state:
        out["state_note"] = NO_STATE.format(algo=nets.label)
    for name, x in tr.states.items():  # x [T, N, F]
        clusters = cluster_cosine(x[-1], k)
        out[f"{name}_state_clusters"] = clusters
        out[f"ari_{name}_state"] = adjusted_rand_index(clusters, groups)
        out[f"ari_{name}_state_vs_assignment"] = adjusted_rand_index(clusters, assign)
        out[f"{name}_state_spread"] = float(cosine_distance(x[-1]).max())
        out[f"{name}_projection_ones"] = normalized_projection(x, ones_direction(x.shape[-1]))
        out[f"{name}_projection_pc1"] = normalized_projection(x, principal_direction(x))
    return out


def clustering_command(
    checkpoint: Positional[str],
    args: Annotated[ClusteringArgs, tyro.conf.arg(name="")] = ClusteringArgs(),
    out: str = "docs/results/clustering",
) -> Path:
    """Paper Fig. 3: one episode where agents split into groups; agents coloured by their
    reward, consumers' areas scaled by demand; the value network's LGTC state trajectories
    (normalized projection on a fixed unit vector); adjusted Rand index of the reward clusters
    and of the state clusters against the groups by served consumer.

    Writes ``out/results.json`` and ``out/clustering_rewards.png``,
    ``out/clustering_states.png`` (the latter only for networks with a state). Returns the
    JSON path.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        args: the episode.
        out: output folder.
    """
    res = run_clustering(checkpoint, args)
    path = write_json(Path(out) / "results.json", res)
    plot_clustering(path)
    msg = f"ARI(reward clusters, groups) = {res['ari_reward']:.3f}"
    if "ari_value_state" in res:
        msg += f", ARI(value-state clusters, groups) = {res['ari_value_state']:.3f}"
    print(f"[clustering] {res['n_groups']} groups; {msg}")
    if res["state_note"]:
        print(f"[clustering] {res['state_note']}")
    print(f"[clustering] wrote {path}")
    return path


def _group_colors(groups: list[int]) -> list:
    from lgtc.eval.plots import plt

    cmap = plt.cm.tab10.colors
    return [cmap[g % 10] if g >= 0 else (0.6, 0.6, 0.6) for g in groups]


def plot_clustering(results: str | Path, out: str | Path | None = None) -> list[Path]:
    """Redraw the clustering figures from ``results.json`` alone (into ``out``, default: the
    JSON's folder): ``clustering_rewards.png`` (positions coloured by reward; consumers with
    areas scaled by demand; reward per agent over time by group) and, when the run had a
    state, ``clustering_states.png`` (normalized projections of the value network's state)."""
    from matplotlib.patches import Circle

    from lgtc.eval.plots import place_labels, plt, save_figure

    d = read_json(results, EXPERIMENT)
    folder = Path(out) if out is not None else Path(results).parent
    groups = d["groups"]
    cols = _group_colors(groups)
    pos, cpos = np.asarray(d["final_pos"]), np.asarray(d["consumer_pos"])
    rad, dem = np.asarray(d["consumer_radius"]), np.asarray(d["demand0"]).sum(-1)
    rewards = np.asarray(d["rewards"], dtype=float)
    fig, (ax, ax_t) = plt.subplots(
        1, 2, figsize=(12, 4.8), width_ratios=(1, 1.2), layout="constrained"
    )
    scale = dem / max(dem.mean(), 1e-12)
    for m in range(len(cpos)):
        ax.add_patch(Circle(cpos[m, :2], rad[m] * np.sqrt(scale[m]), fc="pink", alpha=0.55, lw=0))
        ax.add_patch(Circle(cpos[m, :2], rad[m], fc="none", ec="#d62728", ls="--", lw=0.8))
    ax.scatter(cpos[:, 0], cpos[:, 1], c="#d62728", s=30, zorder=3, label="consumers")
    for i, g in enumerate(groups):
        if g >= 0:
            ax.plot(*zip(pos[i, :2], cpos[g, :2]), color=cols[i], lw=0.6, alpha=0.6)
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=rewards, cmap="viridis", s=60, edgecolors=cols,
                    linewidths=1.5, zorder=4)  # fmt: skip
    fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label=f"reward (mean of last {d['reward_window']} steps)")  # fmt: skip
    ax.set(xlim=(-1.05, 1.05), ylim=(-1.05, 1.05), aspect="equal",
           title=f"final positions ({d['n_groups']} groups), ARI(reward) = {d['ari_reward']:.2f}")  # fmt: skip
    ax.title.set_fontsize(9)
    traj = np.asarray(d["reward_trajectory"], dtype=float)
    w = int(d["reward_window"])
    kernel = np.ones(w) / w
    t = (np.arange(traj.shape[0]) + 1) * d["dt"]
    for i in range(traj.shape[1]):
        smooth = np.convolve(traj[:, i], kernel, mode="full")[: len(t)]
        ax_t.plot(t, smooth, color=cols[i], lw=1.2, label=f"agent {i} -> c{groups[i]}")
    ax_t.set(xlabel="time (s)", ylabel=f"reward ({w}-step moving mean)",
             title="agents' rewards, coloured by served consumer")  # fmt: skip
    ax_t.title.set_fontsize(9)
    ax_t.grid(alpha=0.3)
    ax_t.legend(fontsize=6, ncol=2)
    # Consumer names, then each agent's index and reward, placed so that none overlap.
    place_labels(ax, [*cpos[:, :2], *pos[:, :2]],
                 [f"c{m}" for m in range(len(cpos))] + [f"{i}: {rewards[i]:.3f}" for i in range(len(pos))])  # fmt: skip
    files = [save_figure(fig, folder / "clustering_rewards.png")]
    if "value_projection_ones" in d:
        files.append(_plot_states(d, cols, folder))
    return files


def _plot_states(d: dict, cols: list, folder: Path) -> Path:
    from lgtc.eval.plots import plt, save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharex=True)
    for ax, key, title in (
        (axes[0], "value_projection_ones", "on the unit vector 1/sqrt(F)"),
        (axes[1], "value_projection_pc1", "on the first principal direction"),
    ):
        proj = nan_array(d[key])
        t = np.arange(proj.shape[0]) * d["dt"]
        for i in range(proj.shape[1]):
            ax.plot(t, proj[:, i], color=cols[i], lw=1.2, label=f"agent {i} -> c{d['groups'][i]}")
        ax.set(xlabel="time (s)", ylabel="<x_i / |x_i|, u>", title=f"value-network state {title}")
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"ARI(value-state clusters, groups) = {d['ari_value_state']:.2f}", fontsize=9)
    return save_figure(fig, folder / "clustering_states.png")
