"""Who re-covers a consumer that an event uncovered? (issue 21)

On the adaptation suite's episodes of a scenario (its seeds, batches and event rule), for the
expert or a checkpoint's policy: the first consumer that the event left needing an agent with
nobody at it (``experiments.common.coverage``) and that an agent reaches again afterwards,
and whether that agent carries a kind the consumer still requires (``common.served``) or
arrives with nothing it wants (an agent parked there to meet Eq. QP's one-agent-per-consumer
constraint).

    PYTHONPATH=src python benchmarks/adapt_who_covers.py loss [CHECKPOINT]
"""

from __future__ import annotations

import argparse
import json

import torch

from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.policy import policy_from_checkpoint
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.adapt import SCENARIOS, AdaptArgs, scenario_env
from lgtc.experiments.common import agents_at, coverage, served
from lgtc.threads import set_threads


def who_covers(scenario: str, checkpoint: str | None, episodes: int) -> dict[str, int]:
    """Counts ``{"events_uncovering", "recovered_by_serving", "recovered_by_parked"}``."""
    a = AdaptArgs(episodes=episodes)
    if checkpoint is None:  # the expert on the default task (observations do not matter)
        train, policy = EnvConfig(), None
    else:
        policy, tc = policy_from_checkpoint(checkpoint)
        train = tc.env
    cfg, _ = scenario_env(train, scenario, a)
    policy = Expert(cfg) if policy is None else policy
    counts = {"events_uncovering": 0, "recovered_by_serving": 0, "recovered_by_parked": 0}
    st: dict = {}

    def on_reset(env: ResourceEnv) -> None:
        st.update(t=0, lost=None, done=torch.zeros(env.B, dtype=torch.bool))

    def on_step(s: Step) -> None:
        env = s.env
        at = agents_at(env)  # [B, N, M]
        needs, cov = coverage(env, at)  # [B, M]
        t, ev = st["t"], env.event_step  # the row of step t is the state after it
        st["t"] = t + 1
        if t == 0:
            st["lost"] = torch.zeros_like(needs)
        hit = (ev == t).unsqueeze(-1) & needs & ~cov  # left uncovered by the event
        counts["events_uncovering"] += int(hit.any(-1).sum())
        st["lost"] |= hit
        back = (ev < t).unsqueeze(-1) & st["lost"] & cov & ~st["done"].unsqueeze(-1)
        if back.any():
            ok = served(env, at)
            for b in back.any(-1).nonzero().flatten().tolist():
                m = int(back[b].nonzero()[0])
                key = "recovered_by_serving" if bool(ok[b, m]) else "recovered_by_parked"
                counts[key] += 1
                st["done"][b] = True

    seed = a.seed + 1000 * SCENARIOS.index(scenario)
    run_episodes(cfg, policy, a.episodes, seed, a.batch_size, on_reset=on_reset, on_step=on_step)
    return counts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", choices=[s for s in SCENARIOS if s != "discharge"])
    p.add_argument("checkpoint", nargs="?", default=None)
    p.add_argument("--episodes", type=int, default=100)
    args = p.parse_args()
    set_threads(1)
    out = who_covers(args.scenario, args.checkpoint, args.episodes)
    who = args.checkpoint or "expert"
    print(json.dumps({"scenario": args.scenario, "method": who, **out}))


if __name__ == "__main__":
    main()
