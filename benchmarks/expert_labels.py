"""Cost of the teacher's velocity labels (issue 21: the training CPU-minutes of the adaptation
recipes): the expert's joint collision-avoidance QP (``lgtc.control.joint_qp.JointQP``) on
the states a student visits in training.

The states are recorded once: a checkpoint's policy (its training task, events included) run
for ``--steps`` steps on ``--envs`` environments, one training iteration by default, with the
expert's nominal command ``u_ref`` at every state. Then, on those same states, side by side in
one run:

- one environment per call with each QP through ``qpsolvers`` (how ``Expert.act`` labelled
  before issue 21's fifth round);
- the whole batch per call, each failing environment's constraint matrix built for that QP
  alone, daqp called directly (the fifth round);
- ``JointQP.solve_batch`` today: the pair rows of the whole batch built at once, the
  polytope rows built once per team size, a QP's matrix one concatenation.

The commands must agree bit for bit; printed are the CPU seconds of each, their ratios and
the share of states that needed a QP. The last line is one JSON object.

    python benchmarks/expert_labels.py [CHECKPOINT] [--steps 192] [--envs 32] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import qpsolvers
import torch

from lgtc.control import Expert
from lgtc.env import ResourceEnv
from lgtc.eval.policy import load_networks
from lgtc.threads import set_threads

CHECKPOINT = "docs/results/checkpoints/default"  # the recommended policy (its team of 10 and 4)


def record(checkpoint: str, steps: int, envs: int, seed: int):
    """``(expert, [(pos, u_ref, active)] per step)`` on the policy's own states."""
    nets = load_networks(checkpoint)
    env_cfg = nets.cfg.env
    env = ResourceEnv(env_cfg, batch_size=envs, seed=seed)
    policy, expert = nets.net_policy(), Expert(env_cfg)
    obs, states = env.observe(), []
    with torch.no_grad():
        for _ in range(steps):
            pos = env.pos.detach().double().numpy().copy()
            states.append((pos, expert.reference(env), env.active.numpy().copy()))
            obs = env.step(policy(env, obs))[0]
    return expert, states


def per_env_qpsolvers(qp, states) -> list[np.ndarray]:
    """One environment per call (``solve``), each QP through ``qpsolvers.solve_qp``: the loop
    of ``Expert.act`` before this change."""
    direct = qp._solve
    qp._solve = lambda P, q, G, h, lb, ub: qpsolvers.solve_qp(
        P, q, G, h, lb=lb, ub=ub, solver=qp.solver
    )
    try:
        return [np.stack([qp.solve(p[b], u[b], a[b]) for b in range(len(p))]) for p, u, a in states]
    finally:
        qp._solve = direct


def _one_qp(qp, pos, u_ref, li, lj, dp, h):
    """One environment's QP with its matrix built for that QP alone (``JointQP._qp`` of
    issue 21's fifth round): the pair rows, the polytope rows and the bounds per call."""
    q, n = pos.shape
    nv, E, L = q * n, len(li), len(qp.dirs)
    G = np.zeros((E + q * L, nv))
    rows, k = np.arange(E)[:, None], np.arange(n)
    G[rows, li[:, None] * n + k] = -2 * dp
    G[rows, lj[:, None] * n + k] = 2 * dp
    speed = G[E:].reshape(q, L, q, n)
    speed[np.arange(q), :, np.arange(q), :] = qp.dirs
    h_all = np.full(E + q * L, qp.bound)
    h_all[:E] = qp.gamma * h
    lo = np.minimum(np.maximum((-qp.arena - pos) / qp.dt, -qp.v_max), 0.0)
    hi = np.maximum(np.minimum((qp.arena - pos) / qp.dt, qp.v_max), 0.0)
    x = qp._qp(G, h_all, u_ref, lo, hi)  # the solve and its slack fallback are today's
    return x


def per_qp_build(qp, states) -> list[np.ndarray]:
    """The batch's pairs and safety test at once, each failing environment's matrix built on
    its own (issue 21's fifth round)."""
    out = []
    for pos, u_ref, active in states:
        u = np.where(active[..., None], u_ref, 0.0)
        b, i, j, dp, h, bad = qp.close_pairs(pos, u, active)
        start = np.searchsorted(b, np.arange(len(pos) + 1))
        for e in np.flatnonzero(bad):
            s = slice(start[e], start[e + 1])
            ie, je = i[s], j[s]
            mark = np.zeros(pos.shape[1], dtype=bool)
            mark[ie], mark[je] = True, True
            agents = np.flatnonzero(mark)
            loc = -np.ones(pos.shape[1], dtype=np.int64)
            loc[agents] = np.arange(len(agents))
            u[e, agents] = _one_qp(qp, pos[e, agents], u[e, agents], loc[ie], loc[je], dp[s], h[s])
        out.append(u)
    return out


def batched(qp, states) -> list[np.ndarray]:
    return [qp.solve_batch(p, u, a) for p, u, a in states]


def _cpu(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t)
    return best, out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", nargs="?", default=CHECKPOINT)
    ap.add_argument("--steps", type=int, default=192)
    ap.add_argument("--envs", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    set_threads(1)
    expert, states = record(a.checkpoint, a.steps, a.envs, a.seed)
    qp = expert.qp
    n0 = qp.n_qp
    t_old, old = _cpu(lambda: per_env_qpsolvers(qp, states), a.repeats)
    qp_share = (qp.n_qp - n0) / a.repeats / (a.steps * a.envs)
    t_mid, mid = _cpu(lambda: per_qp_build(qp, states), a.repeats)
    t_new, new = _cpu(lambda: batched(qp, states), a.repeats)
    same = all(
        x.tobytes() == y.tobytes() == z.tobytes() for x, y, z in zip(old, mid, new, strict=True)
    )
    res = {
        "benchmark": "expert_labels", "checkpoint": a.checkpoint, "steps": a.steps,
        "envs": a.envs, "states_with_qp": round(qp_share, 4),
        "per_env_qpsolvers_cpu_s": round(t_old, 3), "per_qp_build_cpu_s": round(t_mid, 3),
        "batched_direct_cpu_s": round(t_new, 3), "speedup": round(t_old / t_new, 2),
        "speedup_over_per_qp_build": round(t_mid / t_new, 2), "bit_for_bit": same,
        "machine": platform.processor() or platform.machine(),
    }  # fmt: skip
    print(
        f"{a.steps} steps x {a.envs} envs, {qp_share:.0%} of the states need a QP: per-env + "
        f"qpsolvers {t_old:.2f} CPU-s, batched with each QP's matrix built alone {t_mid:.2f}, "
        f"batched with the pair rows built for the batch (today) {t_new:.2f} CPU-s "
        f"({t_old / t_new:.2f}x, {t_mid / t_new:.2f}x); same commands bit for bit: {same}"
    )
    print(json.dumps(res))
    if not same:
        raise SystemExit("the batched commands differ from the per-environment ones")
    return res


if __name__ == "__main__":
    main()
