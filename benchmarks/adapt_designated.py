"""Does the student know it is the one to re-cover? (issue 21.2) On the adaptation suite's
``loss`` and ``drain`` episodes (its seeds and batches), for every consumer that the event
leaves uncovered (it needs something and no agent is inside), the *designated* agents are
those that Eq. QP's assignment (``env.assignment``, recomputed at the event for the student's
own positions) sends there on the step after the event. Over the second after the event
(``--window`` steps), per designated agent: the share of steps where the student's attention
selects that consumer (``Aux.selected``), its mean attention weight there, and whether the
agent is inside the consumer's area by the episode's end; and the same two attention figures
for the agents that the assignment keeps where they are (the stayers), as a reference.

    python benchmarks/adapt_designated.py RUN_OR_CHECKPOINT [--window 20]

Prints one JSON object per scenario.
"""

from __future__ import annotations

import argparse
import json

import torch

from lgtc.eval.policy import policy_from_checkpoint
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.adapt import AdaptArgs, scenario_env
from lgtc.experiments.common import agents_at, coverage
from lgtc.threads import set_threads


def _scenario(policy, env_cfg, a: AdaptArgs, seed: int, window: int) -> dict:
    stats = {"events": 0, "uncovering": 0, "designated": 0, "designated_select": 0.0,
             "designated_xi": 0.0, "designated_reached": 0, "stayer_select": 0.0,
             "stayer_agents": 0}  # fmt: skip
    track: dict = {}
    seen: set[int] = set()
    track_start: dict[int, int] = {}

    def on_reset(env) -> None:
        track.clear()
        seen.clear()

    def on_step(s: Step) -> None:
        env, aux = s.env, policy.aux
        t = int(env.steps.max())  # steps done in every env of the batch
        at = agents_at(env)  # [B, N, M]
        needs, cov = coverage(env, at)
        for b in range(env.B):
            if b not in seen and bool(env.event_done[b]):  # the event's step: who goes where
                seen.add(b)
                track_start[b] = t
                stats["events"] += 1
                open_m = (needs[b] & ~cov[b]).nonzero().flatten().tolist()
                if not open_m:
                    continue
                stats["uncovering"] += 1
                a_b = env.assignment[b]
                des = [(i, m) for m in open_m for i in (a_b == m).nonzero().flatten().tolist()
                       if bool(env.active[b, i])]  # fmt: skip
                own = at[b].float().argmax(-1)  # the consumer each agent is at (if any)
                stay = [i for i in range(env.cfg.n_agents) if bool(env.active[b, i])
                        and bool(at[b, i].any()) and int(a_b[i]) == int(own[i])]  # fmt: skip
                track[b] = {"des": des, "stay": stay, "sel": {}, "xi": {}, "ssel": 0.0, "n": 0}
            if b in track and t < track_start[b] + window:
                tr = track[b]
                for i, m in tr["des"]:
                    tr["sel"][(i, m)] = tr["sel"].get((i, m), 0) + int(aux.selected[b, i] == m)
                    tr["xi"][(i, m)] = tr["xi"].get((i, m), 0.0) + float(aux.xi[b, i, m])
                tr["ssel"] += sum(int(aux.selected[b, i] == own_m)
                                  for i in tr["stay"]
                                  for own_m in [int(at[b, i].float().argmax())])  # fmt: skip
                tr["n"] += 1
        if t == env_cfg.max_steps:
            for b, tr in track.items():
                n = max(tr["n"], 1)
                for i, m in tr["des"]:
                    stats["designated"] += 1
                    stats["designated_select"] += tr["sel"].get((i, m), 0) / n
                    stats["designated_xi"] += tr["xi"].get((i, m), 0.0) / n
                    stats["designated_reached"] += int(at[b, i, m])
                stats["stayer_select"] += tr["ssel"] / n
                stats["stayer_agents"] += len(tr["stay"])

    run_episodes(env_cfg, policy, a.episodes, seed, a.batch_size, on_reset=on_reset,
                 on_step=on_step)  # fmt: skip
    d = max(stats["designated"], 1)
    return {
        "events": stats["events"],
        "uncovering": stats["uncovering"],
        "designated_agents": stats["designated"],
        "designated_select_share": stats["designated_select"] / d,
        "designated_mean_xi": stats["designated_xi"] / d,
        "designated_reached_by_end": stats["designated_reached"] / d,
        "stayer_select_share": stats["stayer_select"] / max(stats["stayer_agents"], 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("path")
    p.add_argument("--window", type=int, default=20, help="steps after the event (20 = 1 s)")
    args = p.parse_args()
    set_threads(1)
    policy, cfg = policy_from_checkpoint(args.path)
    a = AdaptArgs()
    for name in ("drain", "loss"):
        env_cfg = scenario_env(cfg.env, name, a)[0]
        # the suite's seeds: scenario k of AdaptArgs.scenarios runs seed + 1000 k
        seed = a.seed + 1000 * a.scenarios.index(name)
        out = _scenario(policy, env_cfg, a, seed, args.window)
        print(json.dumps({"scenario": name, **out}))


if __name__ == "__main__":
    with torch.no_grad():
        main()
