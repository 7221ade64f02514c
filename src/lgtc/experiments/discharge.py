"""Discharging scenario (paper Figs. 6-7, docs/semantics.md §7): a battery is drained, the agent
lands, and the team reallocates.

Scenario: ``N = 5`` agents, ``M = 3`` consumers and one persistent resource, the battery. The
network was trained with ``K`` kinds, so the task keeps the checkpoint's ``K`` and kind modes
and uses a single persistent kind (``battery_kind``; default: the first kind that is
persistent in training) as the only kind demanded and carried: every consumer demands
``demand`` of it and every agent carries ``supply``. Positions and radii are drawn from
``seed`` (the env's own scene sampler); the quantities are then set by hand (``set_scene``).
The env is the training task's ``EnvConfig`` with ``discharging=True``, no continuous decay,
``max_steps = duration_s / dt`` and one scripted drain ``(drain_step, agent)``.

Rule for the drained agent (unless ``drain_agent`` is given): the same episode is first run
without the drain up to ``drain_step`` (everything is deterministic, so the real run is the
same until then); the drained agent is the lowest-index agent that is *alone* inside a
consumer's area at that moment (so that its consumer becomes uncovered); if none is alone,
the lowest-index agent of the smallest non-empty group; if no agent is inside any area, the
agent nearest to a consumer. The expert's run picks its own agent by the same rule.

Reallocation time (``metrics.reallocation_time``): from the drain until every consumer with
outstanding demand has an active agent inside its area again, for at least ``hold_s`` seconds
(or until the end); ``None`` and ``recovered: false`` if it never happens.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from tyro.conf import Positional

from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, Policy
from lgtc.env.scenario import Scene, battery_kind_of, discharge_scene, discharge_task
from lgtc.eval.metrics import (
    normalized_projection,
    ones_direction,
    principal_direction,
    reallocation_time,
)
from lgtc.eval.policy import NetPolicy, Networks, load_networks
from lgtc.experiments.common import (
    PolicyStateView,
    StateTracker,
    Trace,
    Tracker,
    record,
    snapshot_to_dict,
    write_json,
)
from lgtc.validation import is_int, is_number, requirer

EXPERIMENT = "discharge"
_require = requirer("DischargeArgs")


@dataclass(frozen=True)
class DischargeArgs:
    """The discharging scenario."""

    seed: int = 0
    """Seed of the positions."""
    drain_time_s: float = 50.0
    """Time of the drain (s); 50 s in the paper."""
    duration_s: float = 95.0
    """Episode length (s); 95 s = 1900 steps at 20 Hz."""
    cbf: bool = True
    """Filter the policy's commands with the decentralized CBF (SafePolicy)."""
    drain_agent: int | None = None
    """The agent to drain (default: the rule of the module docstring)."""
    battery_kind: int | None = None
    """Kind used as the battery (default: the first persistent kind)."""
    n_agents: int = 5
    """N of the scenario."""
    n_consumers: int = 3
    """M of the scenario."""
    demand: float = 1.0
    """Battery demanded by each consumer."""
    supply: float = 0.6
    """Battery carried by each agent (N * supply <= M * demand)."""
    hold_s: float = 1.0
    """Coverage must hold this long to count as re-covered."""
    after_s: float = 2.0
    """The "just after" snapshot is taken this long after the drain."""
    expert: bool = True
    """Also run the centralized expert on the same scenario."""

    def __post_init__(self) -> None:
        for name in ("drain_time_s", "duration_s", "hold_s", "after_s"):
            v = getattr(self, name)
            _require(is_number(v) and v >= 0, name, "finite numbers >= 0", v)
        for name in ("n_agents", "n_consumers"):
            v = getattr(self, name)
            _require(is_int(v) and v >= 1, name, "integers >= 1", v)


def pick_drained_agent(
    pos: np.ndarray, active: np.ndarray, consumer_pos: np.ndarray, radius: np.ndarray
) -> tuple[int, str]:
    """``(agent, rule)`` per the module's rule, from one environment's state (``pos [N, n]``,
    ``active [N]``, ``consumer_pos [M, n]``, ``radius [M]``)."""
    d = np.linalg.norm(pos[:, None, :] - consumer_pos[None, :, :], axis=-1)  # [N, M]
    inside = (d <= radius[None, :]) & active[:, None]
    at = np.where(inside, d, np.inf).argmin(-1)  # nearest area an agent is inside
    is_in = inside.any(-1)
    counts = np.bincount(at[is_in], minlength=len(consumer_pos))
    alone = [i for i in range(len(pos)) if is_in[i] and counts[at[i]] == 1]
    if alone:
        return alone[0], "alone in a consumer's area"
    if is_in.any():
        smallest = min(counts[counts > 0])
        return next(i for i in range(len(pos)) if is_in[i] and counts[at[i]] == smallest), (
            "lowest index of the smallest group (nobody was alone)"
        )
    cand = np.where(active, d.min(-1), np.inf)
    return int(cand.argmin()), "nearest to a consumer (nobody inside an area)"


def _served(pos: np.ndarray, consumer_pos: np.ndarray, active: np.ndarray) -> list[int]:
    d = np.linalg.norm(pos[:, None, :] - consumer_pos[None, :, :], axis=-1)
    return np.where(active, d.argmin(-1), -1).tolist()


def _run(
    cfg: EnvConfig, scene: Scene, make_policy, nets: Networks | None, steps: int,
    snapshot_steps: tuple[int, ...] = (),
) -> Trace:  # fmt: skip
    policy = make_policy(cfg)
    trackers: dict[str, Tracker] = {}
    if nets is not None and nets.has_state:
        if nets.value is not None:
            trackers["value"] = StateTracker(nets.value)
        inner = policy.policy if isinstance(policy, SafePolicy) else policy
        if isinstance(inner, NetPolicy):
            trackers["policy"] = PolicyStateView(inner)
    return record(cfg, policy, steps, 0, scene, trackers, snapshot_steps)


def run_method(train_env: EnvConfig, args: dict, make_policy, nets: Networks | None) -> dict:
    """Probe run (no drain) to pick the agent, then the real run; one method's results.
    ``make_policy(cfg) -> policy``; ``nets``: track the networks' states (None: no states)."""
    N, M, T, s, battery = (args[k] for k in ("n_agents", "n_consumers", "steps", "drain_step", "battery"))  # fmt: skip
    probe_cfg = discharge_task(train_env, N, M, T, battery, None)
    scene = discharge_scene(probe_cfg, **args["scene"])
    agent, rule = args["drain_agent"], "given"
    probe = _run(probe_cfg, scene, make_policy, None, s)
    if agent is None:
        agent, rule = pick_drained_agent(
            probe.pos[-1], probe.active[-1], probe.consumer_pos, probe.consumer_radius
        )
    if not 0 <= agent < N:
        raise ValueError(f"drain_agent={agent!r} is invalid: accepted values are in [0, {N})")
    cfg = discharge_task(train_env, N, M, T, battery, (s, agent))
    shots = (s, min(s + args["after_steps"], T), T)
    tr = _run(cfg, scene, make_policy, nets, T, shots)
    cpos = tr.consumer_pos
    covered = tr.all_covered
    realloc = reallocation_time(covered.tolist(), s, cfg.dt, args["hold_steps"])
    out = {
        "drained_agent": agent,
        "rule": rule,
        "pre_drain_matches_probe": bool(np.allclose(probe.pos, tr.pos[:s])),
        "coverage_lost": not bool(covered[s]),
        "reallocation_time_s": realloc,
        "recovered": realloc is not None,
        "all_covered": covered,
        "uncovered": (tr.needs & ~tr.covered).sum(-1),
        "active": tr.active,
        "served_before": _served(tr.pos[s - 1], cpos, tr.active[s - 1]) if s else None,
        "served_end": _served(tr.pos[-1], cpos, tr.active[-1]),
        "demand_satisfied": float(tr.demand_satisfied[-1]),
        "collisions": int(tr.collisions.sum()),
        "return_per_agent": float(tr.reward.sum(0).mean()),
        "snapshots": {str(k): snapshot_to_dict(v) for k, v in sorted(tr.snapshots.items())},
    }
    if out["served_before"] is not None:
        out["switched_agents"] = [
            i for i, (a, b) in enumerate(zip(out["served_before"], out["served_end"]))
            if a >= 0 and b >= 0 and a != b
        ]  # fmt: skip
    for key, x in tr.states.items():
        out[f"{key}_projection_ones"] = normalized_projection(x, ones_direction(x.shape[-1]))
        if key == "value":
            out["value_projection_pc1"] = normalized_projection(x, principal_direction(x))
    return out


def run_discharge(
    checkpoint: str, args: DischargeArgs = DischargeArgs(), verbose: bool = True
) -> dict:
    """Run the scenario for the policy (and the expert); the results dict."""
    a = args
    nets = load_networks(checkpoint)
    train_env = nets.cfg.env
    dt = train_env.dt
    drain_time_s, duration_s, n_agents, n_consumers = a.drain_time_s, a.duration_s, a.n_agents, a.n_consumers  # fmt: skip
    T, s = round(duration_s / dt), round(drain_time_s / dt)
    if not 1 <= s < T:
        raise ValueError(
            f"drain_time_s={drain_time_s} is invalid: accepted values are in "
            f"[dt={dt}, duration_s={duration_s}) (one step at least before the drain)"
        )
    battery = battery_kind_of(train_env, a.battery_kind)
    run = {
        "n_agents": n_agents, "n_consumers": n_consumers, "steps": T, "drain_step": s,
        "battery": battery, "drain_agent": a.drain_agent, "after_steps": round(a.after_s / dt),
        "hold_steps": max(1, round(a.hold_s / dt)),
        "scene": {"seed": a.seed, "battery": battery, "demand": a.demand, "supply": a.supply},
    }  # fmt: skip

    def make_net(cfg: EnvConfig) -> Policy:
        pol = nets.net_policy()
        return SafePolicy(pol, CBFFilter(CBFConfig.from_env(cfg))) if a.cbf else pol

    methods = {nets.label: (make_net, nets)}
    if a.expert:
        methods["expert"] = (Expert, None)
    t0 = time.perf_counter()
    runs = {}
    for name, (make, n) in methods.items():
        t1 = time.perf_counter()
        runs[name] = run_method(train_env, run, make, n)
        runs[name]["wall_s"] = time.perf_counter() - t1
        if verbose:
            r = runs[name]
            rt = (
                "never" if r["reallocation_time_s"] is None else f"{r['reallocation_time_s']:.2f} s"
            )
            print(
                f"[discharge] {name:<10} drained agent {r['drained_agent']} ({r['rule']}); "
                f"coverage lost: {r['coverage_lost']}; reallocation time {rt}; "
                f"demand satisfied {r['demand_satisfied']:.3f} ({r['wall_s']:.1f} s)",
                flush=True,
            )
    return {
        "experiment": EXPERIMENT,
        "checkpoint": nets.path,
        "method": nets.label,
        "seed": a.seed,
        "dt": dt,
        "steps": T,
        "drain_step": s,
        "drain_time_s": s * dt,
        "duration_s": T * dt,
        "hold_s": run["hold_steps"] * dt,
        "cbf": a.cbf,
        "n_agents": n_agents,
        "n_consumers": n_consumers,
        "n_kinds": train_env.n_kinds,
        "battery_kind": battery,
        "kind_modes": discharge_task(train_env, n_agents, n_consumers, T, battery, None).kind_modes,
        "demand": a.demand,
        "supply": a.supply,
        "state_note": None
        if nets.has_state
        else f"the {nets.label} networks carry no LGTC "
        "state (state_features = 0): state plot skipped",
        "runs": runs,
        "wall_s": time.perf_counter() - t0,
    }


def discharge_command(
    checkpoint: Positional[str],
    args: Annotated[DischargeArgs, tyro.conf.arg(name="")] = DischargeArgs(),
    out: str = "docs/results/discharge",
) -> Path:
    """Paper Figs. 6-7: 5 agents, 3 consumers, one persistent battery each; at
    ``drain_time_s`` one agent's battery is drained and it lands; the team reallocates.

    Reports the reallocation time (drain until every consumer with outstanding demand is
    covered again for ``hold_s``), for the policy (with the decentralized CBF filter) and the
    expert. Writes ``out/results.json``, ``out/discharge_states.png`` (value-network cluster
    states over time, Fig. 7, and uncovered consumers) and ``out/discharge_snapshots.png``
    (before the drain, just after, the end; Fig. 6). Returns the JSON path.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        args: the scenario.
        out: output folder.
    """
    res = run_discharge(checkpoint, args)
    path = write_json(Path(out) / "results.json", res)
    from lgtc.experiments.discharge_plots import plot_discharge

    plot_discharge(path)
    if res["state_note"]:
        print(f"[discharge] {res['state_note']}")
    print(f"[discharge] wrote {path}")
    return path
