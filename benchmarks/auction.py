"""The consensus auction (docs/auction.md) against team size: demand, collisions with and
without the decentralized CBF filter, convergence, messages and CPU per tick; beside it, in
the same run, the learned policy's tick at the largest size and, at the sizes up to
``--others-max``, the heuristic and the learned policy (both ways) and the expert (up to
``--expert-max``) on the same episodes; then the adaptation suite's re-cover rates.

Per ``N`` in ``--sizes`` and ``M`` in ``(4, N // 4)``, on one torch thread, ``--episodes``
held-out episodes (seed ``--seed``, 10^6: batch ``k`` seeded ``seed + k``, ``--batch``
episodes a batch, so up to N = 80 the episodes of docs/results/adapt's neighbours and of the
tables in docs/auction.md), the task of the checkpoint ``--checkpoint`` (the default task,
N = 10, M = 4, 200 steps) with only N and M replaced (Eq. QP 'auto': it feeds only the
reward):

- ``demand``, ``collisions`` (colliding pair-steps per episode), with ``+cbf`` the same
  through ``lgtc.control.cbf.SafePolicy``;
- ``converged_tick_median`` / ``_max``: the first tick at which every agent's table holds the
  same winners and bids and each winner claims its slot (``AuctionPolicy.agreed``), from the
  episode's start (None: not within the episode; ``converged_share``);
- ``messages_sent_per_agent_tick`` (1: one broadcast), ``messages_merged_per_agent_tick``
  (the inbox), ``message_bytes`` (``Message.to_bytes``, dense tables);
- ``tick_cpu_ms``: CPU (``time.process_time``) of one auction tick for the team, the mean over
  the episode's ticks (the policy call only, not the env step or the filter).
- above ``--cbf-max`` agents (default: none) the ``auction+cbf`` row is not run but says why,
  measured at the first reset: the share of agents whose filter QP is infeasible and of agents
  nearer a neighbour than the filter's distance (the arena [-1, 1]^2 holds about 380 agents
  0.11 apart; docs/results.md, "Large teams").

At ``N = --tick-size`` (1,000) with ``M = N / 4``: ``learned_tick_cpu_ms`` and
``auction_tick_cpu_ms``, both on the same observations, ``--reps`` ticks each, and their
ratio. Then, unless
``--adapt-episodes 0``, the adaptation suite (``lgtc.experiments.adapt``, its scenarios and
seeds, ``--adapt-episodes`` per scenario) for the auction, the expert, the heuristic and the
checkpoint's policy. Writes ``--out`` (docs/results/auction.json) atomically after every size
and at the end (``--update``: into the file's rows, the sizes run now replaced; ``runs`` lists
every invocation's arguments) and prints its keys on the last line.

    python benchmarks/auction.py [--sizes 10 40 80 300 1000] [--episodes 10] [--batch 10]
        [--big-episodes 10] [--big-from 300] [--steps 200] [--adapt-episodes 100]
        [--tick-size 1000] [--cbf-max N] [--update]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import torch

from lgtc.checkpoint import atomic_write_text
from lgtc.control.auction import AuctionConfig, Message
from lgtc.control.auction_policy import AuctionPolicy
from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
from lgtc.control.expert import Expert
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.graph import pairwise_dist
from lgtc.eval.policy import load_networks
from lgtc.eval.rollout import run_episodes
from lgtc.threads import set_threads

CKPT = "docs/results/checkpoints/default"


class Measured:
    """The auction, timed and watched: CPU per tick, the first agreed tick per episode."""

    def __init__(self, env_cfg: EnvConfig) -> None:
        self.pol = AuctionPolicy(env_cfg)
        self.cpu: list[float] = []
        self.first: list[int | None] = []
        self._cur: torch.Tensor | None = None

    def __call__(self, env: ResourceEnv, obs):
        t = int(env.steps[0])
        if t == 0:
            self._flush()
            self._cur = torch.full((env.B,), -1, dtype=torch.long)
        c = time.process_time()
        u = self.pol(env, obs)
        self.cpu.append(time.process_time() - c)
        ok = self.pol.agreed(obs.active) & (self._cur < 0)
        self._cur[ok] = t + 1
        return u

    def _flush(self) -> None:
        if self._cur is not None:
            self.first += [None if v < 0 else int(v) for v in self._cur.tolist()]
            self._cur = None

    def stats(self, env_cfg: EnvConfig) -> dict:
        self._flush()
        got = [f for f in self.first if f is not None]
        p = self.pol
        L = p.cfg.n_slots(env_cfg.n_consumers, env_cfg.n_kinds)
        z = torch.zeros(L, dtype=torch.long).numpy()
        msg = Message(0, torch.zeros(env_cfg.dim, dtype=torch.float64).numpy(), z, z - 1, z)
        return {
            "converged_share": len(got) / max(1, len(self.first)),
            "converged_tick_median": statistics.median(got) if got else None,
            "converged_tick_max": max(got) if got else None,
            "messages_sent_per_agent_tick": p.sent / max(1.0, p.sent),
            "messages_merged_per_agent_tick": p.received / max(1.0, p.sent),
            "message_bytes": len(msg.to_bytes()),
            "tick_cpu_ms": 1000 * statistics.fmean(self.cpu),
        }


def _run(env_cfg, pol, a, episodes, batch) -> dict:
    r = run_episodes(env_cfg, pol, episodes, a.seed, batch, steps=a.steps)
    return {k: r[k] for k in ("demand_satisfied", "demand_satisfied_std", "collisions", "wall_s")}


def crowding(env_cfg: EnvConfig, cbf: CBFFilter, seed: int) -> dict:
    """Why a size's filtered rows are not run: at the first reset of its episodes, the share
    of agents whose filter QP is infeasible (the auction's commands) and of agents with a
    neighbour closer than the filter's distance."""
    env = ResourceEnv(env_cfg, batch_size=1, seed=seed)
    obs = env.observe()
    graph = obs.neighbors if obs.neighbors is not None else obs.S
    r = cbf.solve(obs.agent_pos, AuctionPolicy(env_cfg)(env, obs), graph, obs.active)
    d = pairwise_dist(obs.agent_pos, obs.agent_pos)[0].fill_diagonal_(float("inf"))
    return {
        "skipped": f"N > --cbf-max: {env_cfg.n_agents} agents {cbf.cfg.safe_distance} apart do "
        "not fit the arena",
        "infeasible_share_at_reset": float((~r.feasible).float().mean()),
        "agents_closer_than_safe_distance_share": float(
            (d.min(1).values < cbf.cfg.safe_distance).float().mean()
        ),
    }


def size_row(base: EnvConfig, nets, n: int, m: int, a) -> dict:
    """Every figure at one size (module docstring)."""
    env_cfg = replace(base, n_agents=n, n_consumers=m)
    big = n >= a.big_from
    episodes, batch = (a.big_episodes, a.big_batch) if big else (a.episodes, a.batch)
    row: dict = {"n_agents": n, "n_consumers": m, "episodes": episodes, "batch": batch}
    cbf = CBFFilter(CBFConfig.from_env(env_cfg))
    meas = Measured(env_cfg)
    row["auction"] = {**_run(env_cfg, meas, a, episodes, batch), **meas.stats(env_cfg)}
    if a.cbf_max is not None and n > a.cbf_max:
        row["auction+cbf"] = crowding(env_cfg, cbf, a.seed)
    else:
        row["auction+cbf"] = _run(env_cfg, SafePolicy(AuctionPolicy(env_cfg), cbf), a, episodes, batch)  # fmt: skip
    if n <= a.others_max:
        for name, pol in (
            ("heuristic", NearestDemandHeuristic(env_cfg)),
            ("learned", nets.net_policy()),
        ):
            row[name] = _run(env_cfg, pol, a, episodes, batch)
            row[name + "+cbf"] = _run(env_cfg, SafePolicy(pol, cbf), a, episodes, batch)
    if n <= a.expert_max:
        row["expert"] = _run(env_cfg, Expert(env_cfg), a, episodes, batch)
    print(json.dumps(row), flush=True)
    return row


def tick_ratio(base: EnvConfig, nets, n: int, a) -> dict:
    """The learned policy's and the auction's tick at ``N = n``, ``M = n / 4``, on the same
    observations (CPU, median of ``--reps``)."""
    env_cfg = replace(base, n_agents=n, n_consumers=max(1, n // 4))
    env = ResourceEnv(env_cfg, batch_size=1, seed=a.seed)
    obs = env.observe()
    out = {"n_agents": n, "n_consumers": env_cfg.n_consumers}
    for name, pol in (("learned", nets.net_policy()), ("auction", AuctionPolicy(env_cfg))):
        times = []
        with torch.no_grad():
            pol(env, obs)  # warm (and the auction's first round)
            for _ in range(a.reps):
                c = time.process_time()
                pol(env, obs)
                times.append(time.process_time() - c)
        out[f"{name}_tick_cpu_ms"] = 1000 * statistics.median(times)
    out["auction_over_learned"] = out["auction_tick_cpu_ms"] / out["learned_tick_cpu_ms"]
    print(json.dumps(out), flush=True)
    return out


def adapt_rates(a) -> dict:
    """The adaptation suite's re-cover rates (its scenarios and seeds)."""
    from lgtc.experiments.adapt import AdaptArgs, run_adapt

    res = run_adapt((a.checkpoint,), AdaptArgs(episodes=a.adapt_episodes))
    keys = ("events", "recover_rate", "recover_median_s", "demand_after_over_expert", "collisions")
    return {
        name: {label: {k: m[k] for k in keys} for label, m in sc["methods"].items()}
        for name, sc in res["scenarios"].items()
    }


def _write(path: str, out: dict) -> None:
    atomic_write_text(path, json.dumps(out, indent=1))


def _start(a) -> dict:
    """The output so far: with ``--update``, the file's, its rows of the sizes run now dropped."""
    fresh = {"benchmark": "auction", "checkpoint": a.checkpoint, "sizes": [], "runs": []}
    if not (a.update and Path(a.out).is_file()):
        return fresh
    old = json.loads(Path(a.out).read_text())
    if old.get("checkpoint") != a.checkpoint:
        raise SystemExit(f"--update: {a.out} is of checkpoint {old.get('checkpoint')!r}")
    old["sizes"] = [r for r in old["sizes"] if r["n_agents"] not in a.sizes]
    return old


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="*", default=[10, 40, 80, 300, 1000])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--batch", type=int, default=10)
    p.add_argument("--big-from", type=int, default=300, help="sizes from here: --big-*")
    p.add_argument("--big-episodes", type=int, default=10)
    p.add_argument("--big-batch", type=int, default=2)
    p.add_argument("--steps", type=int, default=None, help="default: the whole episode")
    p.add_argument("--seed", type=int, default=10**6)
    p.add_argument("--others-max", type=int, default=80)
    p.add_argument("--cbf-max", type=int, default=None,
                   help="largest N with the filtered auction run (above: why not, measured)")  # fmt: skip
    p.add_argument("--expert-max", type=int, default=10)
    p.add_argument("--tick-size", type=int, default=1000, help="0: no tick comparison")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--adapt-episodes", type=int, default=100)
    p.add_argument("--checkpoint", default=CKPT)
    p.add_argument("--update", action="store_true", help="merge into --out's sizes")
    p.add_argument("--out", default="docs/results/auction.json")
    a = p.parse_args()
    set_threads(1)
    nets = load_networks(a.checkpoint)
    base = replace(nets.cfg.env, assign_solver="auto", event_kinds=())
    t0 = time.process_time()
    out = _start(a)
    out["config"] = {k: getattr(AuctionConfig(), k) for k in AuctionConfig.__dataclass_fields__}
    out["runs"].append(vars(a))
    for n in a.sizes:  # written after every size: a long run leaves what it measured
        for m in sorted({4, max(1, n // 4)}):
            out["sizes"].append(size_row(base, nets, n, m, a))
            out["sizes"].sort(key=lambda r: (r["n_agents"], r["n_consumers"]))
            _write(a.out, out)
    if a.tick_size:
        out["tick"] = tick_ratio(base, nets, a.tick_size, a)
    if a.adapt_episodes:
        out["adapt"] = adapt_rates(a)
        out["adapt_episodes"] = a.adapt_episodes
    out["runs"][-1]["cpu_s"] = time.process_time() - t0
    _write(a.out, out)
    print(json.dumps(sorted(out)))


if __name__ == "__main__":
    main()
