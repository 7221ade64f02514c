"""Latency and throughput of the LGTC policy network (docs/semantics.md §5/§6: 20 Hz decentralized
policy).

One tick = all agents' actions from their observations: policy forward (encoders, U unfolds
of the cell, final MLP), a Gaussian sample and the radial clip to v_max, under
``torch.inference_mode``. The observation (with S) is given, as the environment provides it.

    .venv/bin/python benchmarks/model_latency.py [--reps 1000] [--rounds 5] [--unfolds 1]

Last printed line: one JSON object with ``tick_ms_n10`` (median ms per tick, B=1, N=10, M=4,
K=4, 1 thread, deployment mode ``net.frozen()``), ``tick_ms_n10_plain`` (the same with a plain
call, parameter-derived tensors recomputed every tick) and ``agent_steps_per_s_b1024`` (B=1024,
N=10, ``os.cpu_count()`` threads; ``..._1thread`` with one). Each figure is the minimum over
rounds of the median over ticks, to be robust to other load on a shared machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import time

import torch

from lgtc.env.obs import Obs
from lgtc.models import LGTCNet, ModelConfig, clip_velocity, normalized_adjacency
from lgtc.threads import set_threads


def make_obs(B: int, N: int, M: int, K: int, device: str, seed: int = 0) -> Obs:
    """Random observation: one kind per agent, two per consumer, S from C = 1."""
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(B, N, 2, generator=g) * 2 - 1
    sup = torch.zeros(B, N, K)
    kinds = torch.randint(0, K, (B, N), generator=g)
    sup.scatter_(2, kinds.unsqueeze(-1), torch.rand(B, N, 1, generator=g))
    dem = torch.zeros(B, M, K)
    for b in range(B):
        for m in range(M):
            ks = torch.randperm(K, generator=g)[:2]
            dem[b, m, ks] = 0.5 + 0.5 * torch.rand(2, generator=g)
    active = torch.ones(B, N, dtype=torch.bool)
    obs = Obs(
        agent_pos=pos,
        agent_supply=sup,
        consumer_pos=torch.rand(B, M, 2, generator=g) * 2 - 1,
        consumer_demand=dem,
        consumer_radius=torch.full((B, M), 0.15),
        kind_mode=torch.tensor([i * 2 // K for i in range(K)]),
        S=normalized_adjacency(pos, 1.0, active),
        active=active,
    )
    return obs.to(device)


def tick(net: LGTCNet, obs: Obs, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    out, x, _ = net(obs, x)
    z = torch.addcmul(out.mean, out.std, torch.randn_like(out.mean))
    return clip_velocity(z, net.cfg.v_max), x


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def time_ticks(
    net: LGTCNet, obs: Obs, reps: int, warmup: int, device: str, frozen: bool = True
) -> list[float]:
    """Seconds per tick; ``frozen``: deployment mode (``net.frozen()``, weights fixed)."""
    x = net.initial_state(obs.batch_size, obs.n_agents, device=device)
    times = []
    with torch.inference_mode(), net.frozen() if frozen else contextlib.nullcontext():
        for i in range(warmup + reps):
            _sync(device)
            t0 = time.perf_counter()
            _, x = tick(net, obs, x)
            _sync(device)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return times


def median_ms(net: LGTCNet, obs: Obs, reps: int, device: str, frozen: bool, rounds: int) -> float:
    """Min over ``rounds`` of the median tick (robust to other load on a shared machine)."""
    return min(
        1e3 * statistics.median(time_ticks(net, obs, reps, reps // 10 + 5, device, frozen))
        for _ in range(rounds)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=1000, help="ticks per round at B=1")
    ap.add_argument("--rounds", type=int, default=5, help="rounds (min of medians is reported)")
    ap.add_argument("--reps-big", type=int, default=20, help="ticks per round at B=1024")
    ap.add_argument("--variant", default="lgtc", choices=("lgtc", "ippo"))
    ap.add_argument("--unfolds", type=int, default=ModelConfig().unfolds)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    dev = args.device
    cfg = ModelConfig(variant=args.variant, unfolds=args.unfolds)
    torch.manual_seed(0)
    net = LGTCNet(cfg, "policy").to(dev).eval()
    n_threads = os.cpu_count() or 1
    desc = f"{args.variant}, U={cfg.unfolds}, h={cfg.ode_step}, {dev}"

    set_threads(1)
    obs1 = make_obs(1, 10, 4, 4, dev)
    tick_ms = median_ms(net, obs1, args.reps, dev, True, args.rounds)
    plain_ms = median_ms(net, obs1, args.reps, dev, False, args.rounds)
    print(f"[{desc}] B=1 N=10 M=4 K=4, 1 thread: {tick_ms:.3f} ms/tick (frozen), ", end="")
    print(f"{plain_ms:.3f} ms/tick (plain call)")

    obs_big = make_obs(1024, 10, 4, 4, dev, seed=1)
    rates = {}
    for threads in sorted({1, n_threads}):
        set_threads(threads)
        ms = median_ms(net, obs_big, args.reps_big, dev, True, max(1, args.rounds // 2))
        rates[threads] = 1024 * 10 / (ms / 1e3)
        print(f"[{desc}] B=1024 N=10, {threads} thread(s): {ms:.1f} ms/tick, ", end="")
        print(f"{rates[threads]:,.0f} agent-steps/s")

    result = {
        "tick_ms_n10": round(tick_ms, 4),
        "tick_ms_n10_plain": round(plain_ms, 4),
        "agent_steps_per_s_b1024": round(rates[n_threads]),
        "agent_steps_per_s_b1024_1thread": round(rates[1]),
        "threads": n_threads,
        "variant": args.variant,
        "unfolds": cfg.unfolds,
        "device": dev,
        "torch": torch.__version__,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
