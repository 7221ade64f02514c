"""What a checkpoint observes at large N, varied with its parameters fixed (an evaluation, no
training; docs/experiments/recipes.md, "The recommended recipe against every target"): its own
view (every neighbour in the radius, every consumer), a neighbour cap
(``EnvConfig.comm_max_neighbors``) and each agent's ``ModelConfig.consumer_topk`` nearest
consumers. Per N in ``--sizes`` (M = N / 4), ``--episodes`` unfiltered episodes at seed
``--seed`` (one batch: the same scenes for every view), Eq. QP 'auto' (it feeds only the
reward): demand satisfied and colliding pair-steps per episode.

    python benchmarks/large_team_view.py [--checkpoint docs/results/checkpoints/default]
        [--sizes 40 100 300] [--episodes 4] [--out docs/results/large_team_view.json]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

from lgtc.checkpoint import atomic_write_text
from lgtc.eval.policy import NetPolicy, load_networks
from lgtc.eval.rollout import run_episodes
from lgtc.models import LGTCNet
from lgtc.threads import set_threads

VIEWS = ((None, None), (16, None), (None, 4), (16, 4), (8, 4))  # (neighbour cap, consumer top-k)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="docs/results/checkpoints/default")
    ap.add_argument("--sizes", type=int, nargs="+", default=[40, 100, 300])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--seed", type=int, default=10**6)
    ap.add_argument("--out", default="docs/results/large_team_view.json")
    a = ap.parse_args()
    set_threads(1)
    nets = load_networks(a.checkpoint)
    base = replace(nets.cfg.env, assign_solver="auto")
    rows = []
    for n in a.sizes:
        for cap, topk in VIEWS:
            net = LGTCNet(replace(nets.policy.cfg, consumer_topk=topk), "policy")
            net.load_state_dict(nets.policy.state_dict())
            env = replace(base, n_agents=n, n_consumers=max(1, n // 4), comm_max_neighbors=cap)
            r = run_episodes(
                env, NetPolicy.of(net.eval(), nets.cfg), a.episodes, a.seed, a.episodes
            )
            rows.append({"n_agents": n, "n_consumers": env.n_consumers, "comm_max_neighbors": cap,
                         "consumer_topk": topk, "demand_satisfied": r["demand_satisfied"],
                         "collisions": r["collisions"], "wall_s": r["wall_s"]})  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    out = {
        "benchmark": "large_team_view",
        "checkpoint": a.checkpoint,
        "args": vars(a),
        "rows": rows,
    }
    atomic_write_text(a.out, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
