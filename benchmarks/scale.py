"""Cost against team size (issue 22): env step, team policy tick, expert tick, a training step,
reset with the assignment's gap, and memory, at N = 10 .. 3000 agents (M = N / 4), B = 1.

Per N, on one torch thread (``--threads``), with the committed guided checkpoint's policy
(``docs/results/checkpoints/lgtc-ippo-guided-s2``, the README's recipe) and its task
(``assign_solver`` set to 'auto': its saved 'exact' does not finish above N ~ 100):

- ``reset_s``: a reset (scene sampling + Eq. QP), warm kernels; ``assign_s``: the assignment
  part alone (``ResourceEnv._reassign``); ``rel_gap``: its ``gap / objective``;
- ``step_ms``: ``ResourceEnv.step`` with the policy's actions (mid-episode reassignments
  included); ``tick_ms``: one team policy tick (``NetPolicy``, inference mode);
- ``expert_ms``: one tick of the centralized expert (with its joint CBF-QP); sizes above
  ``--expert-max``, or above the first size whose tick took over ``--expert-budget``
  seconds, are recorded as not computed;
- ``train_ms``: one gradient step of the policy network (forward + backward of a surrogate
  loss on 4 observations): the network part of a training iteration, not a full PPO
  iteration (which adds T x B env steps and policy ticks: see ``step_ms`` and ``tick_ms``);
- ``peak_rss_mb``: the process's peak resident memory after the size (sizes run in increasing
  order, so it is that size's peak or an earlier one's).

Each time is the median over ``--reps`` calls, wall and CPU (``time.process_time``; the
targets use CPU time, the work on one core, which a shared machine disturbs less). Then the
env's agent-steps per second at N = 10, B = 1024 with random actions (as
``benchmarks/env_throughput.py``). Writes ``docs/results/scale.json`` and the log-log plot
``docs/results/scale.png``; the last line printed is the JSON's ``targets``.

    python benchmarks/scale.py [--sizes 10 40 100 300 1000 3000] [--reps 10] [--device auto]
        [--max-neighbors K] [--consumer-topk K] [--delivery auto|dense|sparse]
        [--out docs/results/scale.json]

``--consumer-topk K`` runs the checkpoint's parameters with ``ModelConfig.consumer_topk = K``
(each agent attends to its K nearest consumers; the same parameters, another network: its
actions differ from the checkpoint's own); ``--delivery`` sets ``ResourceEnv.delivery`` (the
step's dense or per-agent delivery and collision penalty; 'auto' by default, as everywhere).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import time
from dataclasses import replace
from pathlib import Path

import torch

from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.policy import NetPolicy, policy_from_checkpoint
from lgtc.models import LGTCNet
from lgtc.models.graph import Neighbors, graph_view, mask_support
from lgtc.threads import set_threads

CKPT = "docs/results/checkpoints/lgtc-ippo-guided-s2"


def timed(fn, reps: int) -> tuple[float, float]:
    """Median (wall ms, CPU ms) of ``reps`` calls of ``fn``."""
    wall, cpu = [], []
    for _ in range(reps):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(1e3 * (time.perf_counter() - t))
        cpu.append(1e3 * (time.process_time() - c))
    return statistics.median(wall), statistics.median(cpu)


def train_step(net, obs) -> None:
    """Forward + backward of the policy on ``obs`` (a surrogate loss: the Gaussian's mean and
    log-std, as a PPO loss reads them)."""
    net.zero_grad(set_to_none=True)
    B, N = obs.active.shape
    out, _, _ = net(obs, net.initial_state(B, N, dtype=obs.agent_pos.dtype))
    (out.mean.square().mean() + out.std.log().mean()).backward()


def assignment(env: ResourceEnv) -> dict:
    """Eq. QP as the env solves it at a reset (same inputs and options): time, gap."""
    from lgtc.assign import solve_assignment

    c = env.cfg
    req = env.requirement().clamp_min(c.assign_demand_floor)
    t = time.perf_counter()
    res = solve_assignment(
        env.supply, req, env._dist(), env.active, method=c.assign_solver,
        time_limit=c.assign_time_limit, rel_gap=c.assign_rel_gap,
        exact_max_agents=c.assign_exact_max_agents,
    )  # fmt: skip
    obj = float(res.objective[0])
    return {
        "assign_s": time.perf_counter() - t,
        "optimal": bool(res.optimal[0]),
        "rel_gap": float(res.gap[0]) / max(1.0, abs(obj)),
    }


_EXPERT = {"over": None}  # the first N whose expert tick exceeded --expert-budget


def expert_cost(N: int, cfg: EnvConfig, env: ResourceEnv, args) -> dict:
    """Median expert tick (ms, wall and CPU) over ``reps // 3`` ticks after one warm-up tick,
    or None where not computed: above ``--expert-max``, or once a tick took longer than
    ``--expert-budget`` seconds (then that size keeps its one tick and larger ones are skipped)."""
    if args.expert_max < N or _EXPERT["over"] is not None:
        return {"expert_ms": None, "expert_cpu_ms": None, "expert_note": "not computed"}
    expert = Expert(cfg)
    t, c = time.perf_counter(), time.process_time()
    expert(env)  # warm-up (slots), timed to decide whether to go on
    first = 1e3 * (time.perf_counter() - t), 1e3 * (time.process_time() - c)
    if first[0] > 1e3 * args.expert_budget:
        _EXPERT["over"] = N
        return {"expert_ms": first[0], "expert_cpu_ms": first[1], "expert_note": "one tick"}
    w, cp = timed(lambda: expert(env), max(1, args.reps // 3))
    return {"expert_ms": w, "expert_cpu_ms": cp}


def one_size(N: int, base: EnvConfig, policy, args, device: torch.device) -> dict:
    """The figures of one team size (see the module doc)."""
    cfg = replace(base, n_agents=N, n_consumers=max(1, N // 4))
    env = ResourceEnv(cfg, batch_size=1, seed=0, device=device)
    env.delivery = args.delivery
    t, c = time.perf_counter(), time.process_time()
    env.reset(seed=1)
    row = {"N": N, "M": cfg.n_consumers, "reset_s": time.perf_counter() - t}
    row["reset_cpu_s"] = time.process_time() - c
    row |= assignment(env)
    obs = env.observe()
    graph = graph_view(mask_support(obs.S, obs.active), policy.net.graph_mode)
    row["graph"] = "sparse" if isinstance(graph, Neighbors) else "dense"
    row["delivery"] = "sparse" if env._sparse() else "dense"
    row["mean_degree"] = float((obs.S > 0).sum(-1).float().mean())
    state = {"obs": obs}
    with torch.inference_mode():
        policy(env, obs)  # warm-up
        row["tick_ms"], row["tick_cpu_ms"] = timed(lambda: policy(env, state["obs"]), args.reps)
        walls, cpus = [], []
        for _ in range(args.reps):  # env.step alone, with the policy's actions
            u = policy(env, state["obs"])
            t, c = time.perf_counter(), time.process_time()
            state["obs"] = env.step(u)[0]
            walls.append(1e3 * (time.perf_counter() - t))
            cpus.append(1e3 * (time.process_time() - c))
        row["step_ms"], row["step_cpu_ms"] = statistics.median(walls), statistics.median(cpus)
    row |= expert_cost(N, cfg, env, args)
    net = policy.net
    obs4 = env.observe().map(lambda v: v.expand(4, *v.shape[1:]).contiguous())
    net.train()
    row["train_ms"], row["train_cpu_ms"] = timed(lambda: train_step(net, obs4), 3)
    net.eval()
    row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return row


def env_rate(B: int, seconds: float, device: torch.device) -> float:
    """Agent-steps per second of ``ResourceEnv.step`` at N = 10 with random actions in the
    ``v_max`` disc (untimed reset at truncation), as ``benchmarks/env_throughput.py``."""
    env = ResourceEnv(EnvConfig(), batch_size=B, seed=0, device=device)
    g = torch.Generator().manual_seed(0)
    pool = []
    for _ in range(8):
        u = torch.randn(B, 10, 2, generator=g)
        r = torch.rand(B, 10, 1, generator=g).sqrt() * 0.999
        pool.append((u / u.norm(dim=-1, keepdim=True) * r).to(device))
    n, spent = 0, 0.0
    while spent < seconds:
        if bool(env.steps[0] >= env.cfg.max_steps):
            env.reset()
        t = time.perf_counter()
        env.step(pool[n % 8])
        spent += time.perf_counter() - t
        n += 1
    return n * B * 10 / spent


def plot(rows: list[dict], path: Path) -> None:
    """Log-log CPU cost against N (ms per call; the assignment in wall ms, it runs to a time
    limit)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for key, label in (("step_cpu_ms", "env step"), ("tick_cpu_ms", "policy tick"),
                       ("expert_cpu_ms", "expert tick"), ("train_cpu_ms", "train step (B=4)"),
                       ("assign_s", "reset assignment (wall)")):  # fmt: skip
        pts = [(r["N"], r[key] * (1e3 if key == "assign_s" else 1)) for r in rows if r[key]]
        if pts:
            ax.loglog(*zip(*pts, strict=True), "o-", label=label)
    ns = [r["N"] for r in rows]
    ax.axhline(20, color="grey", ls=":", lw=1)
    ax.set(xlabel="agents N (M = N/4)", ylabel="CPU ms per call (B = 1, one thread)", xticks=ns)
    ax.set_xticklabels([str(n) for n in ns])
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def targets(rows: list[dict], rate: float) -> dict:
    """The issue's target figures from the rows (None where a size was not run)."""
    by = {r["N"]: r for r in rows}
    out: dict = {}
    if 1000 in by:
        r = by[1000]
        out["n1000_step_plus_tick_ms"] = r["step_ms"] + r["tick_ms"]
        out["n1000_step_plus_tick_cpu_ms"] = r["step_cpu_ms"] + r["tick_cpu_ms"]
        out["n1000_step_plus_tick_target_met"] = out["n1000_step_plus_tick_cpu_ms"] <= 20
        out["n1000_reset_s"], out["n1000_assign_s"] = r["reset_s"], r["assign_s"]
        out["n1000_assign_rel_gap"] = r["rel_gap"]
        out["n1000_reset_target_met"] = r["reset_s"] <= 1
    if 100 in by and 3000 in by:
        per = [by[n]["tick_cpu_ms"] / n for n in (100, 3000)]
        out["tick_per_agent_growth_100_to_3000"] = per[1] / per[0]
        out["tick_per_agent_growth_target_met"] = per[1] / per[0] <= 2
    out["env_agent_steps_per_s_n10_b1024"] = rate
    out["env_agent_steps_per_s_n10_b1024_before"] = 1.09e6  # docs/results.md (issue 2)
    out["env_agent_steps_per_s_n10_b1024_vmas"] = 9.11e4  # same table, VMAS navigation
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 40, 100, 300, 1000, 3000])
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--expert-max", type=int, default=1000, help="largest N for the expert")
    ap.add_argument("--expert-budget", type=float, default=20.0, help="seconds per expert tick")
    ap.add_argument("--max-neighbors", type=int, default=None, help="EnvConfig.comm_max_neighbors")
    ap.add_argument("--consumer-topk", type=int, default=None, help="ModelConfig.consumer_topk")
    ap.add_argument("--delivery", choices=("auto", "dense", "sparse"), default="auto",
                    help="ResourceEnv.delivery")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"), default="cpu")
    ap.add_argument("--rate-seconds", type=float, default=3.0)
    ap.add_argument("--out", default="docs/results/scale.json")
    args = ap.parse_args()
    set_threads(args.threads)
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(auto if args.device == "auto" else args.device)
    policy, cfg = policy_from_checkpoint(CKPT)
    if args.consumer_topk is not None:  # the same parameters on each agent's k nearest
        net = LGTCNet(replace(policy.net.cfg, consumer_topk=args.consumer_topk), "policy")
        net.load_state_dict(policy.net.state_dict())
        policy = NetPolicy(net, squash=policy.squash)
    policy.net.to(device)
    base = replace(cfg.env, assign_solver="auto", comm_max_neighbors=args.max_neighbors)
    ResourceEnv(replace(base, n_agents=60, n_consumers=15), device=device)  # load kernels
    rows = []
    for N in sorted(args.sizes):
        rows.append(one_size(N, base, policy, args, device))
        print(json.dumps(rows[-1]), flush=True)
    rate = env_rate(1024, args.rate_seconds, device)
    out = {
        "device": str(device), "torch_threads": args.threads, "checkpoint": CKPT,
        "comm_max_neighbors": args.max_neighbors, "consumer_topk": args.consumer_topk,
        "delivery": args.delivery, "loadavg_at_end": os.getloadavg(),
        "rows": rows, "targets": targets(rows, rate),
    }  # fmt: skip
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    os.replace(tmp, path)
    plot(rows, path.with_suffix(".png"))
    print(json.dumps(out["targets"]))


if __name__ == "__main__":
    main()
