"""Why an event is never re-covered (issue 21.2): at the last step of the adaptation suite's
``drain`` and ``loss`` episodes (its seeds and batches), per episode left with a consumer whose
persistent demand is open and that no agent is at, whether some agent carrying a missing kind
is *redundant* where it is (spare delivery 0 at its consumer, ``models.relative.
spare_delivery``), at no consumer, or only needed elsewhere.

    python benchmarks/adapt_redundancy.py RUN_OR_CHECKPOINT
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import torch

from lgtc.env.delivery import at_consumer
from lgtc.env.graph import pairwise_dist
from lgtc.eval.policy import policy_from_checkpoint
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.adapt import AdaptArgs, scenario_env
from lgtc.models.relative import spare_delivery
from lgtc.threads import set_threads


def _count(o, kind_modes: tuple[int, ...], stats: dict[str, int]) -> None:
    pers = torch.tensor(kind_modes, dtype=o.agent_supply.dtype).view(1, 1, -1)
    dist = pairwise_dist(o.agent_pos, o.consumer_pos)
    at = at_consumer(dist, o.consumer_radius, o.active)  # [B, N, M]
    spare = spare_delivery(o.agent_supply, dist, o.consumer_radius, o.active,
                           o.consumer_demand0, o.consumer_supply, pers)  # fmt: skip
    need = (o.consumer_demand * pers) > 1e-6  # [B, M, K] open persistent demand
    somewhere = at.any(-1) & o.active  # [B, N]
    redundant = ((at.unsqueeze(-1) * spare).sum((2, 3)) == 0) & somewhere
    uncovered = need & ~at.any(1).unsqueeze(-1)  # [B, M, K] open, nobody at m
    carries = ((o.agent_supply * pers > 0).unsqueeze(2) & uncovered.unsqueeze(1)).any((2, 3))
    carries = carries & o.active
    for b in range(o.agent_pos.shape[0]):
        stats["episodes"] += 1
        if uncovered[b].any():
            stats["uncovered_at_end"] += 1
            stats["redundant_carrier"] += int((carries[b] & redundant[b]).any())
            stats["idle_carrier"] += int((carries[b] & ~somewhere[b]).any())


def main(path: str) -> dict:
    set_threads(1)
    policy, cfg = policy_from_checkpoint(path)
    a, out = AdaptArgs(), {}
    for i, name in enumerate(("drain", "loss")):
        env_cfg = replace(scenario_env(cfg.env, name, a)[0], observe_coverage=True)
        stats = dict.fromkeys(("episodes", "uncovered_at_end", "redundant_carrier",
                               "idle_carrier"), 0)  # fmt: skip

        def on_step(s: Step, stats=stats, env_cfg=env_cfg) -> None:
            if int(s.env.steps.max()) == env_cfg.max_steps:
                _count(s.next_obs, env_cfg.kind_modes, stats)

        run_episodes(env_cfg, policy, a.episodes, a.seed + 1000 * i, a.batch_size,
                     on_step=on_step)  # fmt: skip
        out[name] = stats
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1])
