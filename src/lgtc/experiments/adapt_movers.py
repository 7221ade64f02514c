"""``lgtc experiment adapt-movers``: does the agent that moves change cluster? The paper's
Fig. 7 over many events (docs/experiments, the adaptation page).

On the adaptation suite's episodes of a scenario (its seeds, batches and event rule), for a
checkpoint's deterministic policy: the first consumer that the event left needing an agent
with nobody at it and that an agent reaches again; that agent is the *mover*. Between the
step before the event (``s - 1``) and ``hold_s`` after the re-cover (``a``), over the agents
active at both steps:

- *groups*: the consumer each agent is at (``experiments.common.agents_at``; -1: at none);
- *state clusters*: the LGTC states (``--net policy``: the policy network's, which drives the
  action; ``value``: the value network's, which the paper plots) in as many clusters as
  there are groups at that step (``metrics.cluster_cosine``);
- per agent, the cosine distance of its state at ``s - 1`` to its state at ``a``
  (``state_change``), and the share of its cluster mates it keeps (``co_cluster_jaccard``):
  the mover against the *stayers* (agents at the same consumer at both steps), and in groups
  (the ground truth: the mover has changed group) against state clusters;
- when the mover's state has made half of its change against when it leaves its consumer
  (``state_leads_leaving_s`` > 0: the state moves first);
- the ARI of the state clusters against the groups at both steps (do the clusters mirror
  the groups at all?).

If the consensus carries the reallocation, the mover's state changes more than the stayers'
and its state cluster changes (kept mates < 0.5) while theirs stays.

    lgtc experiment adapt-movers loss CHECKPOINT [--net value] [--out movers.json]
"""

from __future__ import annotations

import json
from typing import Literal

import numpy as np
from tyro.conf import Positional

from lgtc.eval.metrics import (
    adjusted_rand_index,
    cluster_cosine,
    co_cluster_jaccard,
    cosine_distance,
)
from lgtc.eval.policy import load_networks
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.adapt import SCENARIOS, AdaptArgs, _discharge_reset, scenario_env
from lgtc.experiments.common import StateTracker, agents_at, coverage, write_json
from lgtc.threads import set_threads


def _groups(at: np.ndarray) -> np.ndarray:
    """``[N]`` consumer each agent is at, -1 at none, from ``at [N, M]``."""
    return np.where(at.any(-1), at.argmax(-1), -1)


def event_figures(rec: dict, b: int, s: int, hold: int, dt: float) -> dict | None:
    """The figures of episode ``b`` of one recorded batch (``rec``: ``x [T, B, N, F]``,
    ``at [T, B, N, M]``, ``lost [T, B, M]``, ``cov``, ``active``), the event at step ``s``;
    None when no consumer the event uncovered is reached again."""
    lost, cov = rec["lost"][s, b], rec["cov"][:, b]  # [M], [T, M]
    T = cov.shape[0]
    back = [(r, m) for r in range(s + 1, T) for m in np.nonzero(lost & cov[r])[0]]
    if s < 1 or not back:
        return None
    r, m = back[0]
    j = int(np.nonzero(rec["at"][r, b, :, m])[0][0])  # the mover
    a = min(r + hold, T - 1)
    keep = np.nonzero(rec["active"][s - 1, b] & rec["active"][a, b])[0]
    if j not in keep or len(keep) < 3:
        return None
    g0, g1 = _groups(rec["at"][s - 1, b][keep]), _groups(rec["at"][a, b][keep])
    x0, x1 = rec["x"][s - 1, b][keep], rec["x"][a, b][keep]
    c0 = cluster_cosine(x0, min(len(set(g0.tolist())), len(keep)))
    c1 = cluster_cosine(x1, min(len(set(g1.tolist())), len(keep)))
    jj = int(np.nonzero(keep == j)[0][0])
    change = np.array([cosine_distance(np.stack([x0[i], x1[i]]))[0, 1] for i in range(len(keep))])
    stay = [i for i in range(len(keep)) if i != jj and g0[i] >= 0 and g0[i] == g1[i]]
    kept_stay = float(np.mean([co_cluster_jaccard(c0, c1, i) for i in stay])) if stay else None
    # when the mover's state moves (half of its change) against when it leaves its consumer
    xj = rec["x"][s - 1 : a + 1, b, j]  # [a - s + 2, F]
    dj = cosine_distance(xj)[0]  # from its state before the event
    t_state = s - 1 + int(np.argmax(dj >= 0.5 * dj[-1])) if dj[-1] > 0 else None
    gj = _groups(rec["at"][s : a + 1, b, j])  # [a - s + 1]
    left = np.nonzero(gj != g0[jj])[0]
    t_leave = s + int(left[0]) if len(left) else None
    lead = None if t_state is None or t_leave is None else (t_leave - t_state) * dt
    return {
        "from": "consumer" if g0[jj] >= 0 else "transit",
        "mover_state_change": float(change[jj]),
        "stayer_state_change": float(np.median(change[stay])) if stay else None,
        "mover_changes_most": bool(stay) and bool(change[jj] > change[stay].max()),
        "mover_kept_state_mates": co_cluster_jaccard(c0, c1, jj),
        "stayer_kept_state_mates": kept_stay,
        "mover_kept_group_mates": co_cluster_jaccard(g0.tolist(), g1.tolist(), jj),
        "state_leads_leaving_s": lead,
        "ari_before": adjusted_rand_index(c0, g0.tolist()),
        "ari_after": adjusted_rand_index(c1, g1.tolist()),
    }


def movers(scenario: str, checkpoint: str, episodes: int, net: str) -> dict:
    """Every event's figures and their summary (module docstring)."""
    a = AdaptArgs(episodes=episodes)
    nets = load_networks(checkpoint)
    if not nets.has_state:
        raise ValueError(f"checkpoint={checkpoint!r} carries no LGTC state: nothing to cluster")
    cfg, battery = scenario_env(nets.cfg.env, scenario, a)
    seed = a.seed + 1000 * SCENARIOS.index(scenario)
    policy = nets.net_policy()
    tracker = StateTracker(nets.value) if net == "value" else None
    batches: list[dict] = []
    disch = None if battery is None else _discharge_reset(a, battery, seed)

    def on_reset(env) -> None:
        if disch is not None:
            disch(env)
        if tracker is not None:
            tracker.x = None
        batches.append({"env": env, **{k: [] for k in ("x", "at", "lost", "cov", "active")}})

    def on_step(st: Step) -> None:
        rec, env = batches[-1], st.env
        if tracker is not None:
            tracker(env, st.obs)
        at = agents_at(env)  # [B, N, M]
        needs, cov = coverage(env, at)
        x = tracker.x if tracker is not None else policy.x  # [B, N, F]
        for k, v in (("x", x), ("at", at), ("lost", needs & ~cov), ("cov", cov), ("active", env.active)):  # fmt: skip
            rec[k].append(v.detach().cpu().numpy())

    run_episodes(cfg, policy, a.episodes, seed, a.batch_size, on_reset=on_reset, on_step=on_step)
    hold = max(1, round(a.hold_s / cfg.dt))
    events: list[dict] = []
    for rec in batches:
        env = rec.pop("env")
        rec = {k: np.stack(v) for k, v in rec.items()}  # [T, B, ...]
        for b in range(env.B):
            if bool(env.event_done[b]):
                f = event_figures(rec, b, int(env.event_step[b]), hold, cfg.dt)
                if f is not None:
                    events.append(f)
    return {"scenario": scenario, "checkpoint": checkpoint, "net": net, "summary": summarize(events), "events": events}  # fmt: skip


def summarize(events: list[dict]) -> dict:
    """Medians and rates over the events whose mover came from another consumer."""
    ev = [e for e in events if e["from"] == "consumer"]

    def med(k: str) -> float | None:
        v = [e[k] for e in ev if e[k] is not None]
        return float(np.median(v)) if v else None

    def rate(f) -> float | None:
        v = [f(e) for e in ev if e["stayer_kept_state_mates"] is not None]
        return float(np.mean(v)) if v else None

    return {
        "recovered_events": len(events), "movers_from_a_consumer": len(ev),
        "mover_state_change_median": med("mover_state_change"),
        "stayer_state_change_median": med("stayer_state_change"),
        "mover_changes_most_rate": rate(lambda e: e["mover_changes_most"]),
        "mover_changes_state_cluster_rate": rate(lambda e: e["mover_kept_state_mates"] < 0.5),
        "stayer_changes_state_cluster_rate": rate(lambda e: e["stayer_kept_state_mates"] < 0.5),
        "mover_changes_group_rate": rate(lambda e: e["mover_kept_group_mates"] < 0.5),
        "state_leads_leaving_median_s": med("state_leads_leaving_s"),
        "ari_before_median": med("ari_before"), "ari_after_median": med("ari_after"),
    }  # fmt: skip


def adapt_movers_command(
    scenario: Positional[Literal["drain", "loss", "loss2", "join", "demand", "discharge"]],
    checkpoint: Positional[str],
    episodes: int = 100,
    net: Literal["policy", "value"] = "policy",
    out: str | None = None,
) -> dict:
    """Does the agent that moves change cluster (the module's figures, on the adaptation
    suite's episodes of ``scenario``)? Prints the summary as one JSON object; returns every
    event's figures and the summary.

    Args:
        scenario: a scenario of the adaptation suite.
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory of a
            network with an LGTC state.
        episodes: the suite's episodes (one event each).
        net: whose states are clustered: the policy network's (which drives the action) or
            the value network's (which the paper plots).
        out: also write every event's figures here (JSON).
    """
    set_threads(1)
    res = movers(scenario, checkpoint, episodes, net)
    print(json.dumps({k: res[k] for k in ("scenario", "checkpoint", "net", "summary")}))
    if out:
        write_json(out, res)
    return res
