"""The adaptation suite (docs/design.md, "Events and the adaptation suite"): episodes with one
event at a random time, the learned policies, the expert, the heuristic and the consensus
auction (docs/auction.md) on the same episodes.

Scenarios (``lgtc.env.events``): ``drain``, ``loss``, ``loss2``, ``join`` and ``demand`` on the
checkpoint's training task (``steps`` steps, the event in ``event_window * steps``), and
``discharge``, the paper's 5-agent, 3-consumer, one-battery scene of Figs. 6-7
(``lgtc.env.scenario.discharge_scene``, one seed per episode) with a ``drain`` event. Every
method sees the same episodes (``run_episodes``' seeds; held out: far from the training and
evaluation seeds). Per episode and method, after each step ``k`` a consumer is *fine* when it
requires nothing or an active agent is inside its area (``experiments.common.coverage``).

Metrics per scenario and method, over the episodes where the event took place in every
method's run (``env.event_done``):

- ``recover_rate``: the share of events after which the method *re-covers*: every consumer
  that the expert re-covers in its own run of the episode (fine from some step at or after
  the event on, for ``hold_s``; ``metrics.reallocation_time``) is fine again, together, for
  ``hold_s`` within the episode. An episode where the expert re-covers none counts as
  re-covered at 0 s (``vacuous``).
- ``recover_median_s``, ``recover_p90_s``: quantiles of the time to re-cover, an event never
  re-covered counting as infinite (None when the quantile is infinite); ``..._of_recovered``:
  the median over the re-covered events only.
- ``uncovered_by_event``: the share of events that left some such consumer uncovered;
  ``covered_before``: the share in which they were all fine on the step before the event (a
  method that never covered one of them fails to re-cover without having lost it).
- ``demand_after``: the demand open at the event that is met after it: (instantaneous demand
  released from the event on + the persistent demand met, averaged over those steps) / (the
  instantaneous demand open at the event + the persistent demand); ``demand_after_over_expert``
  is its mean over the expert's.
- ``collisions``, ``collisions_after``: colliding pair-steps per episode (all steps / from the
  event on).
- ``recover_served_rate``, ``recover_served_median_s``: the same re-cover test with a consumer
  fine only when the agent inside carries a kind it still requires (``common.served``), against
  the expert's served timeline: the expert meets Eq. QP's one-agent-per-consumer constraint
  mostly with agents that have nothing the consumer wants (docs/design.md), which the
  literal ``recover_rate`` counts as a re-cover.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import tyro
from tyro.conf import Positional

from lgtc.checkpoint import RECOMMENDED, atomic_write_text
from lgtc.control.auction_policy import AuctionPolicy
from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
from lgtc.control.expert import Expert
from lgtc.control.heuristic import NearestDemandHeuristic
from lgtc.env import EnvConfig, Policy, ResourceEnv
from lgtc.env.scenario import Scene, battery_kind_of, discharge_scene, discharge_task
from lgtc.eval.metrics import reallocation_time
from lgtc.eval.policy import load_networks
from lgtc.eval.rollout import Step, run_episodes
from lgtc.experiments.common import agents_at, coverage, served, write_json
from lgtc.validation import is_int, is_number, requirer

EXPERIMENT = "adapt"
SCENARIOS = ("drain", "loss", "loss2", "join", "demand", "discharge")
_require = requirer("AdaptArgs")


@dataclass(frozen=True)
class AdaptArgs:
    """The adaptation suite."""

    scenarios: tuple[str, ...] = SCENARIOS
    """Scenarios to run (a subset of drain, loss, loss2, join, demand, discharge)."""
    episodes: int = 100
    """Episodes (one event each) per scenario."""
    seed: int = 200_000
    """Seed of the first episode batch (scenario ``i`` adds ``1000 i``): held out from the
    training runs and from the learning evaluations (``CompareArgs.eval_seed = 100_000``)."""
    steps: int = 300
    """Episode length of the training-task scenarios (300 = 15 s at 20 Hz)."""
    discharge_steps: int = 600
    """Episode length of the discharge scenario (600 = 30 s)."""
    event_window: tuple[float, float] = (1 / 3, 1 / 2)
    """The event's step is uniform in ``[lo, hi) * steps``."""
    hold_s: float = 1.0
    """Coverage must hold this long to count as re-covered."""
    batch_size: int = 50
    """Episodes stepped together (the env is batched)."""
    heuristic: bool = True
    """Also run the nearest-demand heuristic."""
    auction: bool = True
    """Also run the decentralized consensus auction (docs/auction.md)."""
    cbf: bool = False
    """Also run every method through the decentralized CBF filter, as a robot runs it: a
    ``<method>+cbf`` row beside each (the unfiltered expert stays the reference)."""
    battery_kind: int | None = None
    """Discharge scenario: the battery kind (default: the first persistent kind)."""
    discharge_demand: float = 1.0
    """Discharge scenario: battery demanded by each consumer."""
    discharge_supply: float = 0.6
    """Discharge scenario: battery carried by each agent."""

    def __post_init__(self) -> None:
        _require(
            isinstance(self.scenarios, tuple) and bool(self.scenarios)
            and all(s in SCENARIOS for s in self.scenarios),
            "scenarios", f"a non-empty tuple of names in {SCENARIOS}", self.scenarios,
        )  # fmt: skip
        for name in ("episodes", "steps", "discharge_steps", "batch_size"):
            v = getattr(self, name)
            _require(is_int(v) and v >= 2, name, "integers >= 2", v)
        _require(is_int(self.seed) and self.seed >= 0, "seed", "integers >= 0", self.seed)
        _require(is_number(self.hold_s) and self.hold_s > 0, "hold_s", "numbers > 0", self.hold_s)


def scenario_env(train_env: EnvConfig, name: str, a: AdaptArgs) -> tuple[EnvConfig, int | None]:
    """The scenario's ``EnvConfig`` and, for ``discharge``, its battery kind (else None)."""
    ev = {"event_prob": 1.0, "event_window": a.event_window, "event_target": "covering"}
    if name == "discharge":
        battery = battery_kind_of(train_env, a.battery_kind)
        cfg = discharge_task(train_env, 5, 3, a.discharge_steps, battery, None)
        return replace(cfg, event_kinds=("drain",), **ev), battery
    base = replace(train_env, max_steps=a.steps, random_drain_prob=0.0, drain_events=())
    return replace(base, event_kinds=(name,), **ev), None


def _task(env: EnvConfig) -> EnvConfig:
    """The training task without its events and random drains (the suite sets its own)."""
    d = EnvConfig()
    return replace(
        env, event_kinds=(), event_prob=d.event_prob, event_window=d.event_window,
        event_target=d.event_target, random_drain_prob=0.0, drain_events=(),
    )  # fmt: skip


def _discharge_reset(a: AdaptArgs, battery: int, seed: int):
    """``on_reset`` that gives each episode of a batch its own discharge scene."""
    count = [0]

    def on_reset(env: ResourceEnv) -> None:
        first = seed + count[0]
        count[0] += env.B
        scenes = [
            discharge_scene(env.cfg, first + e, battery, a.discharge_demand, a.discharge_supply)
            for e in range(env.B)
        ]
        env.set_scene(Scene(*(torch.cat([getattr(s, f) for s in scenes]) for f in Scene.__dataclass_fields__)))  # fmt: skip

    return on_reset


def collect(
    cfg: EnvConfig, policy: Policy, episodes: int, seed: int, batch_size: int, on_reset=None
) -> dict[str, np.ndarray]:
    """Run the episodes and keep what the metrics need, per episode ``e``: ``fine [E, T, M]``,
    ``event_step [E]``, ``event_done [E]``, ``demand_after [E]``, ``collisions [E]`` and
    ``collisions_after [E]``."""
    inst = torch.tensor(cfg.kind_modes) == 0
    batches: list[dict] = []

    def reset(env: ResourceEnv) -> None:
        if on_reset is not None:
            on_reset(env)
        batches.append({"env": env, "fine": [], "served": [], "rel": [], "pers": [], "rem": [],
                        "coll": []})  # fmt: skip

    def on_step(s: Step) -> None:
        rows, env = batches[-1], s.env
        at = agents_at(env)  # [B, N, M], once for both rules
        needs, cov = coverage(env, at)
        rows["fine"].append((cov | ~needs).cpu().numpy())
        rows["served"].append((served(env, at) | ~needs).cpu().numpy())
        rows["rel"].append(s.info["released_at"][..., inst].sum((1, 2)).double().cpu().numpy())
        rows["pers"].append(s.info["delivered_at"][..., ~inst].sum((1, 2)).double().cpu().numpy())
        rows["rem"].append((env.remaining[..., inst]).sum((1, 2)).double().cpu().numpy())
        rows["coll"].append(s.info["collisions"].cpu().numpy())

    run_episodes(cfg, policy, episodes, seed, batch_size, on_reset=reset, on_step=on_step)
    out: dict[str, list] = {k: [] for k in ("fine", "served", "event_step", "event_done", "demand_after", "collisions", "collisions_after")}  # fmt: skip
    for rows in batches:
        env = rows.pop("env")
        r = {k: np.stack(v, axis=1) for k, v in rows.items()}  # [B, T, ...]
        s = env.event_step.cpu().numpy()
        T = r["rel"].shape[1]
        after = np.arange(T)[None, :] >= s[:, None]  # [B, T]
        b = np.arange(env.B)
        open_inst = r["rem"][b, s] + r["rel"][b, s]
        pers_total = env.demand0[..., ~inst].sum((1, 2)).double().cpu().numpy()
        met = (r["rel"] * after).sum(1) + (r["pers"] * after).sum(1) / after.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out["demand_after"].append(met / (open_inst + pers_total))
        out["fine"].append(r["fine"])
        out["served"].append(r["served"])
        out["event_step"].append(s)
        out["event_done"].append(env.event_done.cpu().numpy())
        out["collisions"].append(r["coll"].sum(1))
        out["collisions_after"].append((r["coll"] * after).sum(1))
    return {k: np.concatenate(v) for k, v in out.items()}


def recover_time(
    fine: np.ndarray, expert_fine: np.ndarray, s: int, dt: float, hold: int
) -> tuple[float | None, bool, bool, bool]:
    """One episode's ``(time to re-cover or None, vacuous, uncovered_by_event,
    covered_before)`` of a method whose timeline is ``fine [T, M]``, against the expert's
    ``expert_fine [T, M]`` (module docstring); the event at step ``s`` (``covered_before``:
    those consumers were all fine on the step before it)."""
    keep = [m for m in range(fine.shape[1]) if reallocation_time(expert_fine[:, m], s, dt, hold) is not None]  # fmt: skip
    if not keep:
        return 0.0, True, False, True
    together = fine[:, keep].all(-1)
    before = bool(together[s - 1]) if s >= 1 else True
    return reallocation_time(together, s, dt, hold), False, not bool(together[s]), before


def _quantile(t: np.ndarray, q: float) -> float | None:
    v = float(np.quantile(t, q, method="inverted_cdf")) if len(t) else float("inf")
    return v if np.isfinite(v) else None


def _ratio(a: np.ndarray, b: np.ndarray) -> float | None:
    """``nanmean(a) / nanmean(b)``, None where either has no finite value."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    return float(a.mean() / b.mean()) if len(a) and len(b) and b.mean() > 0 else None


def summarize(runs: dict[str, dict], dt: float, hold: int) -> dict[str, dict]:
    """Per method, the suite's metrics (module docstring) from ``collect``'s outputs;
    ``runs`` must hold ``"expert"``."""
    ex = runs["expert"]
    done = np.logical_and.reduce([r["event_done"] for r in runs.values()])
    idx = np.nonzero(done)[0]
    out: dict[str, dict] = {}
    for name, r in runs.items():
        times, vac, lost, before = [], 0, 0, 0
        for e in idx:
            s = int(ex["event_step"][e])
            t, v, u, c = recover_time(r["fine"][e], ex["fine"][e], s, dt, hold)
            times.append(t)
            vac, lost, before = vac + v, lost + u, before + c
        arr = np.array([np.inf if t is None else t for t in times], dtype=np.float64)
        ok = np.isfinite(arr)
        da = r["demand_after"][idx] if len(idx) else np.array([np.nan])
        out[name] = {
            "events": len(idx),
            "recover_rate": float(ok.mean()) if len(idx) else None,
            "recover_median_s": _quantile(arr, 0.5),
            "recover_p90_s": _quantile(arr, 0.9),
            "recover_median_s_of_recovered": float(np.median(arr[ok])) if ok.any() else None,
            "uncovered_by_event": lost / max(len(idx), 1),
            "covered_before": before / max(len(idx), 1),
            "vacuous": vac,
            "demand_after": float(np.nanmean(da)) if np.isfinite(da).any() else None,
            "demand_after_over_expert": _ratio(da, ex["demand_after"][idx]),
            "collisions": float(r["collisions"][idx].mean()) if len(idx) else None,
            "collisions_after": float(r["collisions_after"][idx].mean()) if len(idx) else None,
            "recover_times_s": times,
        }
        if "served" in r and "served" in ex:  # the same metrics with served coverage
            st = [recover_time(r["served"][e], ex["served"][e], int(ex["event_step"][e]), dt,
                               hold)[0] for e in idx]  # fmt: skip
            sa = np.array([np.inf if t is None else t for t in st], dtype=np.float64)
            out[name]["recover_served_rate"] = float(np.isfinite(sa).mean()) if len(idx) else None
            out[name]["recover_served_median_s"] = _quantile(sa, 0.5)
    return out


def _makers(nets: dict, a: AdaptArgs) -> dict:
    """``label -> (EnvConfig -> Policy)`` of the methods of a scenario: the expert (the
    reference), the heuristic and the auction where asked, the checkpoints' policies; with
    ``cbf`` each beside its filtered run."""
    makers: dict = {"expert": lambda c: Expert(c)}
    if a.heuristic:
        makers["heuristic"] = lambda c: NearestDemandHeuristic(c)
    if a.auction:
        makers["auction"] = lambda c: AuctionPolicy(c)
    for label, n in nets.items():
        makers[label] = lambda c, n=n: n.net_policy()
    if not a.cbf:
        return makers

    def filtered(make):
        return lambda c: SafePolicy(make(c), CBFFilter(CBFConfig.from_env(c)))

    return {
        k: v for label, m in makers.items() for k, v in ((label, m), (label + "+cbf", filtered(m)))
    }


def run_adapt(
    checkpoints: tuple[str, ...], a: AdaptArgs = AdaptArgs(), verbose: bool = True
) -> dict:
    """Run the suite for the checkpoints' policies, the expert (and the heuristic)."""
    if not checkpoints:
        raise ValueError("checkpoints=() is invalid: accepted values are one checkpoint or more")
    nets = {Path(c).resolve().name: load_networks(c) for c in checkpoints}
    envs = {_task(n.cfg.env) for n in nets.values()}
    if len(envs) != 1:
        raise ValueError(
            f"checkpoints={checkpoints!r} are invalid: accepted values share one training task"
        )
    train_env = envs.pop()
    results: dict = {}
    for i, name in enumerate(a.scenarios):
        cfg, battery = scenario_env(train_env, name, a)
        seed = a.seed + 1000 * i
        runs, cost = {}, {}
        makers = _makers(nets, a)
        for label, make in makers.items():
            t0, c0 = time.perf_counter(), time.process_time()
            on_reset = None if battery is None else _discharge_reset(a, battery, seed)
            runs[label] = collect(cfg, make(cfg), a.episodes, seed, a.batch_size, on_reset)
            cost[label] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
        hold = max(1, round(a.hold_s / cfg.dt))
        summary = summarize(runs, cfg.dt, hold)
        for label in summary:
            summary[label].update(cost[label])
        results[name] = {
            "n_agents": cfg.n_agents, "n_consumers": cfg.n_consumers, "steps": cfg.max_steps,
            "seed": seed, "methods": summary,
        }  # fmt: skip
        if verbose:
            from lgtc.experiments.adapt_report import fmt

            for label, m in summary.items():
                med = m["recover_median_s"]
                print(
                    f"[adapt] {name:<9} {label:<28} events {m['events']}  re-cover "
                    f"{fmt(m['recover_rate'], '.2f')}  median "
                    f"{'never' if med is None else f'{med:.2f} s'}  demand after / expert "
                    f"{fmt(m['demand_after_over_expert'], '.3f')}  collisions "
                    f"{fmt(m['collisions'], '.1f')}  ({m['wall_s']:.1f} s wall, "
                    f"{m['cpu_s']:.1f} s CPU)",
                    flush=True,
                )
    return {
        "experiment": EXPERIMENT,
        "checkpoints": {k: n.path for k, n in nets.items()},
        "args": asdict(a),
        "dt": train_env.dt,
        "scenarios": results,
    }


def adapt_command(
    checkpoints: Positional[tuple[str, ...]] = (RECOMMENDED,),
    args: Annotated[AdaptArgs, tyro.conf.arg(name="")] = AdaptArgs(),
    out: str = "docs/results/adapt",
    summary: str | None = None,
) -> Path:
    """The adaptation suite (docs/design.md, "Events and the adaptation suite"): one event per
    episode (drain, loss, loss2, join, demand, the paper's discharge scene), the checkpoints'
    policies, the expert, the heuristic and the consensus auction on the same held-out
    episodes (``--cbf``: each also through the decentralized CBF filter). Writes
    ``out/results.json`` (every event's
    re-cover time), ``out/table.md``, ``out/recover_times.png`` (the distributions beside the
    expert's) and the keys of every scenario and method in ``summary``. Returns the JSON path.

    Args:
        checkpoints: run directories (their latest checkpoint) or checkpoint directories, of
            one training task; default: the recommended policy
            (docs/results/checkpoints/default).
        args: the suite.
        out: output folder.
        summary: the summary JSON (the benchmark keys); None: ``<out>.json`` beside the folder
            (``docs/results/adapt.json`` for the default ``out``), '' for none.
    """
    from lgtc.experiments.adapt_report import adapt_summary, adapt_table, plot_adapt

    res = run_adapt(checkpoints, args)
    path = write_json(Path(out) / "results.json", res)
    text = adapt_table(res)
    atomic_write_text(Path(out) / "table.md", text)
    plot_adapt(path)
    if summary is None:
        summary = str(Path(out).with_suffix(".json"))
    if summary:
        write_json(summary, adapt_summary(res))
    print(text)
    print(f"[adapt] wrote {path}")
    return path
