"""From a checkpoint to robots, measured (docs/deploy.md): ONNX parity and speed, the
decentralized multi-process runtime against the batched simulator, and quadrotor dynamics.

    .venv/bin/python benchmarks/deploy.py --checkpoint RUN_DIR [--out DIR] [--parts ...]

Figures (the last printed line is one JSON object with all of them):

- ``onnx_max_abs_diff``: the per-agent graphs (message + step, assembled over the team by the
  protocol) against the torch team tick, largest action difference over ``--episodes`` (10)
  recorded episodes; ``onnx_team_max_abs_diff`` the same for the team-tick graph. Goal <= 1e-5.
- ``onnx_speedup_vs_torch``: team tick at N = 10, one thread: torch (``net.frozen()``,
  inference mode) median ms over onnxruntime's median ms, on the same recorded observations
  (min over rounds of the medians, robust to other load). Goal >= 2.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

PARTS = ("export",)


def export_figures(checkpoint: str, out: Path, episodes: int, reps: int, rounds: int) -> dict:
    from lgtc.configio import to_dict
    from lgtc.deploy.export import OnnxTeam, export_policy, parity, record_episodes
    from lgtc.eval.policy import load_networks

    nets = load_networks(checkpoint)
    net, cfg = nets.policy, nets.cfg
    squash = cfg.spec.squash
    d = out / "export"
    t0 = time.perf_counter()
    export_policy(net, cfg.env, d, squash=squash, config=to_dict(cfg), source=nets.path)
    export_s = time.perf_counter() - t0
    p = parity(d, net, cfg.env, episodes=episodes, seed=0, squash=squash)
    print(
        f"[export] {export_s:.1f} s; parity over {episodes} episodes, {p['agent_ticks']} "
        f"agent-ticks: per-agent {p['max_abs_diff_agent']:.3g}, team {p['max_abs_diff_team']:.3g}"
    )

    # speed: team tick at N = 10 (the task's N when it is 10), one thread, same observations
    from dataclasses import replace

    env10 = cfg.env if cfg.env.n_agents == 10 else replace(cfg.env, n_agents=10)
    obs_seq, _ = record_episodes(net, env10, 1, 123, squash, steps=min(50, env10.max_steps))
    torch.set_num_threads(1)
    team = OnnxTeam(d, threads=1)
    F = net.cfg.state_features
    feeds = [team.feed(o, np.zeros((1, 10, F), np.float32)) for o in obs_seq]
    x0 = net.initial_state(1, 10)

    def torch_round() -> float:
        ts = []
        with torch.inference_mode(), net.frozen():
            for k in range(reps):
                o = obs_seq[k % len(obs_seq)]
                t = time.perf_counter()
                out_, _, _ = net(o, x0)
                out_.action(net.cfg.v_max, squash)
                ts.append(time.perf_counter() - t)
        return statistics.median(ts[reps // 10 :])

    def onnx_round() -> float:
        ts = []
        for k in range(reps):
            f = feeds[k % len(feeds)]
            t = time.perf_counter()
            team.run(f)
            ts.append(time.perf_counter() - t)
        return statistics.median(ts[reps // 10 :])

    t_torch = min(torch_round() for _ in range(rounds))
    t_onnx = min(onnx_round() for _ in range(rounds))
    print(
        f"[export] team tick N=10, 1 thread: torch {1e3 * t_torch:.3f} ms, onnxruntime "
        f"{1e3 * t_onnx:.3f} ms, speed-up {t_torch / t_onnx:.2f}"
    )
    return {
        "onnx_max_abs_diff": p["max_abs_diff_agent"],
        "onnx_team_max_abs_diff": p["max_abs_diff_team"],
        "onnx_parity_episodes": episodes,
        "onnx_speedup_vs_torch": round(t_torch / t_onnx, 3),
        "team_tick_ms_torch_n10": round(1e3 * t_torch, 4),
        "team_tick_ms_onnx_n10": round(1e3 * t_onnx, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="run or checkpoint directory")
    ap.add_argument("--out", default=None, help="output directory (default: a temporary one)")
    ap.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    ap.add_argument("--episodes", type=int, default=10, help="parity episodes")
    ap.add_argument("--reps", type=int, default=500, help="ticks per timing round")
    ap.add_argument("--rounds", type=int, default=5, help="timing rounds (min of medians)")
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lgtc-deploy-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"checkpoint": str(args.checkpoint), "out": str(out)}
    if "export" in args.parts:
        result.update(export_figures(args.checkpoint, out, args.episodes, args.reps, args.rounds))
    result.update(
        cpu_count=os.cpu_count(), load_avg_1min=round(os.getloadavg()[0], 2),
        torch=torch.__version__, python=sys.version.split()[0],
    )  # fmt: skip
    print(json.dumps(result))


if __name__ == "__main__":
    main()
