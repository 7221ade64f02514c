"""Environment throughput on CPU: lgtc ``ResourceEnv`` vs VMAS, and reset (assignment) rate.

Measures, for B in {1, 64, 1024} (default ``EnvConfig``: N = 10 agents, M = 4 consumers,
K = 4 kinds):

- agent-steps per second of ``ResourceEnv.step`` with random actions uniform in the
  ``v_max`` disc (only ``step`` is timed; the batch is reset, untimed, at truncation);
- the same for VMAS ``navigation`` with ``n_agents=10``, continuous actions, CPU and its
  defaults (collisions on, hence a 12-ray lidar per agent in the observation), and, as a
  lighter reference, ``navigation`` with ``collisions=False`` (no lidar, no collision forces);
- environment resets per second (``reset()`` of the whole batch; a reset samples the scene
  and solves the exact assignment of Eq. QP for every environment).

Each figure: a warm-up, then ``--repeats`` rounds (default 3) of at least ``--seconds``
(default 2) of timed calls, interleaved between lgtc and VMAS at the same B so that both see
the same machine load; the best round is kept (robust to a shared machine). Threads: torch's
default for the machine unless ``--threads`` (printed, and in the JSON). The last line printed
is one JSON object of the figures.

Usage: ``python benchmarks/env_throughput.py [--seconds 2] [--repeats 3] [--batches 1,64,1024]
[--threads T] [--no-vmas] [--profile]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable

import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.threads import set_threads


def disc_actions(pool: int, shape: tuple[int, ...], v_max: float, gen: torch.Generator) -> list:
    """``pool`` tensors of ``shape = (..., 2)``, uniform in the disc of radius ``v_max``."""
    out = []
    for _ in range(pool):
        r = v_max * torch.rand(shape[:-1], generator=gen).sqrt()
        th = 2 * math.pi * torch.rand(shape[:-1], generator=gen)
        out.append(torch.stack([r * th.cos(), r * th.sin()], dim=-1))
    return out


def timed(step: Callable[[int], float], seconds: float) -> float:
    """Call ``step(k)`` (it returns the seconds to count) until ``seconds`` are counted;
    returns calls per counted second."""
    n, spent = 0, 0.0
    while spent < seconds:
        spent += step(n)
        n += 1
    return n / spent


def lgtc_stepper(cfg: EnvConfig, B: int) -> Callable[[int], float]:
    """Timed ``ResourceEnv.step`` at batch ``B`` (the batch is reset, untimed, at truncation)."""
    env = ResourceEnv(cfg, batch_size=B, seed=0)
    acts = disc_actions(32, (B, cfg.n_agents, cfg.dim), cfg.v_max, torch.Generator().manual_seed(1))

    def one(k: int) -> float:
        if int(env.steps[0]) >= cfg.max_steps:
            env.reset()
        t0 = time.perf_counter()
        env.step(acts[k % len(acts)])
        return time.perf_counter() - t0

    return one


def lgtc_resetter(cfg: EnvConfig, B: int) -> Callable[[int], float]:
    """Timed batched ``reset()`` (scene sampling and the exact assignment for all ``B``)."""
    env = ResourceEnv(cfg, batch_size=B, seed=0)

    def one(k: int) -> float:
        t0 = time.perf_counter()
        env.reset()
        return time.perf_counter() - t0

    return one


def vmas_stepper(B: int, n_agents: int, collisions: bool) -> Callable[[int], float]:
    """Timed VMAS ``navigation`` step at batch ``B`` (continuous actions, CPU)."""
    import vmas

    env = vmas.make_env(
        "navigation",
        num_envs=B,
        device="cpu",
        continuous_actions=True,
        seed=0,
        n_agents=n_agents,
        collisions=collisions,
    )
    env.reset()
    u = float(env.agents[0].u_range)
    acts = [
        list(a.unbind(0))
        for a in disc_actions(32, (n_agents, B, 2), u, torch.Generator().manual_seed(1))
    ]

    def one(k: int) -> float:
        t0 = time.perf_counter()
        env.step(acts[k % len(acts)])
        return time.perf_counter() - t0

    return one


def best_of(
    runners: dict[str, Callable[[int], float]], seconds: float, repeats: int, warmup: int
) -> dict[str, float]:
    """Calls per second of each runner: warm-up, then ``repeats`` rounds of ``seconds`` each,
    interleaved across runners (so that all see the same machine load); the best round."""
    for run in runners.values():
        for k in range(warmup):
            run(k)
    best = dict.fromkeys(runners, 0.0)
    for _ in range(repeats):
        for name, run in runners.items():
            best[name] = max(best[name], timed(run, seconds))
    return best


def profile_step(cfg: EnvConfig, B: int, steps: int = 100) -> None:
    """Print the torch profiler's top operators for ``steps`` steps at batch ``B``."""
    from torch.profiler import ProfilerActivity, profile

    env = ResourceEnv(cfg, batch_size=B, seed=0)
    acts = disc_actions(8, (B, cfg.n_agents, cfg.dim), cfg.v_max, torch.Generator().manual_seed(1))
    for k in range(20):
        env.step(acts[k % 8])
    env.reset()
    with profile(activities=[ProfilerActivity.CPU], with_stack=False) as prof:
        for k in range(steps):
            if int(env.steps[0]) >= cfg.max_steps:
                env.reset()
            env.step(acts[k % 8])
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="timed seconds per figure")
    ap.add_argument("--batches", default="1,64,1024", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds; best is kept")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--no-vmas", action="store_true", help="skip the VMAS comparison")
    ap.add_argument("--profile", action="store_true", help="torch-profile step at the largest B")
    args = ap.parse_args()
    batches = [int(b) for b in args.batches.split(",")]
    cfg = EnvConfig()
    torch.manual_seed(0)
    if args.threads is not None:
        set_threads(args.threads)
    threads = torch.get_num_threads()
    load0 = os.getloadavg()[0]
    try:
        if args.no_vmas:
            raise ImportError("--no-vmas")
        import vmas

        vmas_version: str | None = getattr(vmas, "__version__", "unknown")
    except ImportError as e:
        vmas_version = None
        print(f"vmas not available ({e}): VMAS figures are null (pip install -e '.[bench]')")
    print(
        f"torch {torch.__version__}, threads {threads}, {platform.processor() or platform.machine()}, "
        f"N={cfg.n_agents} M={cfg.n_consumers} K={cfg.n_kinds} T={cfg.max_steps}, vmas {vmas_version}"
    )
    res: dict[str, object] = {
        "torch_threads": threads,
        "cpu_count": os.cpu_count(),
        "seconds_per_round": args.seconds,
        "repeats": args.repeats,
        "n_agents": cfg.n_agents,
        "n_consumers": cfg.n_consumers,
        "vmas_version": vmas_version,
        "vmas_scenario": vmas_version and "navigation(n_agents=10, collisions=True, 12-ray lidar)",
    }
    N = cfg.n_agents
    for B in batches:
        runners = {"lgtc": lgtc_stepper(cfg, B)}
        if vmas_version is not None:
            runners["vmas"] = vmas_stepper(B, N, collisions=True)
            runners["vmas_nocoll"] = vmas_stepper(B, N, collisions=False)
        rate = {k: v * B * N for k, v in best_of(runners, args.seconds, args.repeats, 20).items()}
        ours, vm, vm_free = rate["lgtc"], rate.get("vmas"), rate.get("vmas_nocoll")
        res[f"agent_steps_per_s_b{B}"] = ours
        line = f"B={B:5d}  lgtc {ours:11.4g} agent-steps/s"
        if vm is not None and vm_free is not None:
            line += (
                f" | vmas navigation {vm:11.4g} (lgtc x{ours / vm:.2f})"
                f" | vmas navigation no-collisions {vm_free:11.4g} (lgtc x{ours / vm_free:.2f})"
            )
        res[f"vmas_agent_steps_per_s_b{B}"] = vm
        res[f"ratio_vs_vmas_b{B}"] = None if vm is None else ours / vm
        res[f"vmas_nocoll_agent_steps_per_s_b{B}"] = vm_free
        res[f"ratio_vs_vmas_nocoll_b{B}"] = None if vm_free is None else ours / vm_free
        print(line, flush=True)
    for B in batches:
        r = best_of({"reset": lgtc_resetter(cfg, B)}, args.seconds, args.repeats, 3)["reset"]
        res[f"env_resets_per_s_b{B}"] = r * B
        print(
            f"B={B:5d}  reset (scene + exact assignment) {r * B:10.4g} envs/s "
            f"= {r:8.4g} batched reset() calls/s",
            flush=True,
        )
    if args.profile:
        profile_step(cfg, max(batches))
    loads = [load0, os.getloadavg()[0]]
    res["load_avg_1min"] = loads
    if max(loads) > (os.cpu_count() or 1) - 0.5:
        print(
            f"warning: machine load {loads} (1-min, start/end) is near or above "
            f"{os.cpu_count()} CPUs: figures with {threads} threads are unreliable "
            "(try --threads 1 on a shared machine)"
        )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
