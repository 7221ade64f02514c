"""From a checkpoint to robots, measured (docs/deploy.md): ONNX parity and speed, the
decentralized multi-process runtime against the batched simulator, and quadrotor dynamics.

    .venv/bin/python benchmarks/deploy.py [--checkpoint RUN_DIR] [--out DIR] [--parts ...]

The checkpoint defaults to the recommended one, ``docs/results/checkpoints/default`` (a
presence-reading network: the consumers' beacon is part of the runtime's messages). Every
``deploy sim`` run here uses ``--on-miss`` (default ``stop``: a robot without a set-point
hovers, and its neighbours keep avoiding it where it last was until it is landed) and
``--clock`` (default ``wall``; ``tick``: the deadlines in ticks, so the ratios measure the
protocol, not the machine's load; the deadline figures are then 0 by construction).

Figures (the last printed line is one JSON object with all of them):

- ``onnx_max_abs_diff``: the per-agent graphs (message + step, assembled over the team by the
  protocol) against the torch team tick, largest action difference over ``--episodes`` (10)
  recorded episodes; ``onnx_team_max_abs_diff`` the same for the team-tick graph. Goal <= 1e-5.
- ``onnx_speedup_vs_torch``: team tick at N = 10, one thread: torch (``net.frozen()``,
  inference mode) median ms over onnxruntime's median ms, on the same recorded observations
  (min over rounds of the medians, robust to other load). Goal >= 2.
- ``runtime_over_batched_loss0``: demand satisfied of ``lgtc deploy sim`` (one process per
  agent, Zenoh on loopback, the local CBF filter, 20 Hz wall-clock) over ``lgtc eval``'s
  (the torch team policy in the batched simulator, no filter) on the same ``--runtime-episodes``
  seeds (episode k: seed k, B = 1), no faults; goal >= 0.98. ``..._cbf_`` : the same over the
  batched simulator with the same CBF filter (``SafePolicy``), the like-for-like reference.
  ``runtime_over_batched_loss20``: the same at 20 % message loss; goal >= 0.9.
- ``deadline_misses_n10``: ticks of the first 200-step N = 10 episode (no faults) in which
  some agent's set-point missed the 50 ms deadline; goal 0 (``..._all``: over all episodes).
- ``reallocation_s_after_kill``: on the training task (N = 10, M = 4, seed ``--seed``), the
  agent alone at a consumer at ``--kill-s`` (5 s; picked on a batched probe run of the same
  scene, the rule of ``lgtc experiment discharge``) is SIGKILLed; seconds until its consumer
  has an active agent inside its area again (held 1 s; null: not within the episode of
  ``--kill-duration-s``). Goal <= 10 s. ``..._batched``: the same policy in the batched
  simulator with the agent disabled at the kill tick (the reference). ``..._discharge``: the
  paper's hardware scenario (5 agents, 3 consumers, one persistent battery kind), killed at
  ``--kill-s-discharge`` (15 s) of a ``--kill-duration-s-discharge`` (35 s) episode.
- ``runtime_over_batched_kill2``: on the training task (seed ``--seed``), two agents (the
  rule above, then the same rule with the first one out) SIGKILLed at once at ``--kill-s``
  (``--fault kill:A@5s --fault kill:B@5s``): demand satisfied over that of the batched run
  with the same CBF filter and the same two agents disabled at the same tick; goal >= 0.95.
- ``runtime_over_batched_burst30``: ``--fault loss:0.3,burst=5`` (30 % of the messages lost in
  bursts of mean length 5, a Gilbert-Elliott chain per link) over ``lgtc eval``, same seeds
  as ``..._loss0``; goal >= 0.9 (``..._cbf_``: over the batched run with the filter).
- ``stall_*``: the agent of the kill rule stalled (SIGSTOP) at ``--kill-s`` for ``--stall-s``
  (1 s, more than the 0.5 s set-point timeout, so it is landed): whether and when it is back in
  the team (``stall_back_after_s``: from the stall's end to its first set-point on time), and
  the deadline misses outside the stall (goal 0).
- ``quadrotor_over_integrator``: demand satisfied of ``deploy sim --dynamics quadrotor``
  (MuJoCo Crazyflie-size quadrotors, the stopping-point CBF filter of docs/deploy.md §4) over
  ``deploy sim`` with single integrators, same ``--quadrotor-episodes`` (10) seeds, no faults;
  goal >= 0.95, with ``collisions_quadrotor`` = 0 and ``min_pairwise_distance_quadrotor`` >= the
  safety distance 0.11 (``safe_distance``).

Every part's wall time and CPU time (this process, and its children: the agent processes) are
in ``timings``.

- ``presence_neighbours_over_beacon``: what the consumer beacon is worth against each agent
  counting a consumer's presence and supply from its own and its neighbours' positions (and
  supplies, as if the messages carried them): demand satisfied of the per-agent graphs in the
  batched simulator (no filter, ``--presence-episodes`` (10) episodes, seeds ``--seed`` + k)
  with each agent's own count over the same with the beacon's exact one (the env's ``Obs``);
  ``presence_count_error``: the fraction of (agent, consumer, tick) whose own count differs.
- ``deploy_scale`` (the ``scale`` part): one process per agent at N = ``--scale-agents``
  (M = N / 4), one 200-tick episode each on the wall clock (whatever ``--clock`` says), no
  faults: per N, the ticks with a deadline miss, stale messages, set-point p99, agent CPU per
  tick, demand, colliding pair-steps; ``deploy_scale_max_agents_no_miss``: the largest N with
  no tick missed on this machine (goal: 50); ``deploy_scale_misses_n50``. ``--merge`` adds a
  part's figures to an existing ``--summary`` file (``merged_runs`` records each such run).
- ``collisions_under_faults``: colliding pair-steps (pairs of active agents, i.e. robots still
  flying, closer than ``collision_eps``) of every ``deploy sim`` run above, by run, with its
  minimum pairwise distance; ``collisions_under_faults_total`` their sum. Goal 0.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lgtc.threads import set_threads

PARTS = ("export", "presence", "runtime", "kill", "faults", "quadrotor", "scale")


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
    set_threads(1)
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


def _agents_tick(agent, obs, x: np.ndarray, own_count: bool) -> tuple[np.ndarray, np.ndarray, int, int]:  # fmt: skip
    """One team tick of the per-agent graphs (B = 1) with the consumers' broadcasts from the
    beacon (``obs``'s) or, ``own_count``, each agent's count over itself and its neighbours;
    ``(actions [N, n], state, differing counts, counts)``."""
    from lgtc.deploy.agent import at_consumer_np
    from lgtc.deploy.export import obs_broadcasts
    from lgtc.models.graph import mask_support

    o = obs.map(lambda v: v[0])
    pos, sup = o.agent_pos.numpy(), o.agent_supply.numpy()
    cpos, cdem, crad = o.consumer_pos.numpy(), o.consumer_demand.numpy(), o.consumer_radius.numpy()
    mode = o.kind_mode.numpy().astype(np.int64)
    active = o.active.numpy().astype(bool)
    S = mask_support(o.S.unsqueeze(0), o.active.unsqueeze(0))[0].numpy()
    bc = obs_broadcasts(o)
    N, n = pos.shape
    F = x.shape[-1]
    msgs = {i: agent.message(pos[i], sup[i], mode, x[i] if F else None) for i in range(N) if active[i]}  # fmt: skip
    act, xn, diff, total = np.zeros((N, n), np.float32), np.zeros_like(x), 0, 0
    for i in msgs:
        nb = [j for j in range(N) if S[i, j] > 0]
        mine = bc
        if own_count:
            team = [i, *nb]
            at = at_consumer_np(pos[team], cpos, crad)  # [1 + J, M]
            pers = (mode == 1).astype(np.float32)
            mine = {**bc, "consumer_present": at.sum(0).astype(np.float32)}
            if "consumer_supply" in bc:
                mine["consumer_supply"] = (at.T.astype(np.float32) @ (sup[team] * pers)).astype(np.float32)  # fmt: skip
            diff += int((mine["consumer_present"] != bc["consumer_present"]).sum())
            total += len(crad)
        nm = np.stack([msgs[j] for j in nb]) if nb else np.zeros((0, len(msgs[i])), np.float32)
        a, x_i = agent.step(pos[i], sup[i], cpos, cdem, crad, mode, nm, S[i, nb], x[i] if F else None, mine)  # fmt: skip
        act[i] = a
        if F:
            xn[i] = x_i
    return act, xn, diff, total


def presence_figures(checkpoint: str, out: Path, episodes: int, seed: int) -> dict:
    """The beacon against each agent's own count (module docstring)."""
    import torch

    from lgtc.deploy.export import OnnxAgent
    from lgtc.env import ResourceEnv
    from lgtc.eval.policy import load_networks

    agent = OnnxAgent(_ensure_export(checkpoint, out))
    if "consumer_present" not in agent.manifest.get("broadcasts", []):
        print("[presence] the network does not read the presence count: skipped")
        return {"presence_neighbours_over_beacon": None}
    env_cfg = load_networks(checkpoint).cfg.env
    res: dict = {}
    for own in (False, True):
        ds, diff, total = [], 0, 0
        for ep in range(episodes):
            env = ResourceEnv(env_cfg, 1, seed=seed + ep)
            x = np.zeros((env_cfg.n_agents, agent.manifest["state_dim"]), np.float32)
            for _ in range(env_cfg.max_steps):
                a, x, d, t = _agents_tick(agent, env.observe(), x, own)
                diff, total = diff + d, total + t
                env.step(torch.from_numpy(a).to(env.pos.dtype).unsqueeze(0))
            ds.append(float(env.demand_satisfied()[0]))
        res[own] = (float(np.mean(ds)), diff / max(total, 1))
        print(f"[presence] {'own count' if own else 'beacon'}: demand satisfied {res[own][0]:.4f}")
    return {
        "presence_neighbours_over_beacon": round(res[True][0] / res[False][0], 4),
        "demand_satisfied_beacon": round(res[False][0], 4),
        "demand_satisfied_own_count": round(res[True][0], 4),
        "presence_count_error": round(res[True][1], 4),
        "presence_episodes": episodes,
    }


def _batched(checkpoint: str, env_cfg, episodes: int, seed: int, cbf: bool) -> dict:
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_episodes

    pol = load_networks(checkpoint).net_policy()
    if cbf:
        pol = SafePolicy(pol, CBFFilter(CBFConfig.from_env(env_cfg)))
    return run_episodes(env_cfg, pol, episodes, seed, 1)


#: ``--on-miss`` and ``--clock`` of every ``deploy sim`` run (set by ``main``).
ON_MISS = ["stop"]
CLOCK = ["wall"]
#: Per run: colliding pair-steps (per episode, summed) and the minimum pairwise distance.
COLLISIONS: dict = {}


def _deploy(checkpoint: str, out: Path, export_dir: Path, **kw) -> dict:
    from lgtc.deploy.runtime import DeployConfig, run_deploy

    kw.setdefault("on_miss", ON_MISS[0])
    kw.setdefault("clock", CLOCK[0])
    t = time.perf_counter()
    res = run_deploy(DeployConfig(checkpoint, out=str(out), export_dir=str(export_dir), **kw))
    r, m = res["runtime"], res["deploy-sim"]
    COLLISIONS[out.name] = {
        "colliding_pair_steps": float(sum(m["per_episode"]["collisions"])),
        "min_pairwise_distance": round(r["min_pairwise_distance"], 4),
    }
    print(
        f"[runtime] {kw}: demand satisfied {m['demand_satisfied']:.4f}, deadline-miss ticks "
        f"{r['miss_ticks']}/{r['ticks']}, stale {100 * r['stale_fraction']:.1f} %, set-point "
        f"p99 {r['setpoint_ms_p99']} ms, left {r['processes_left']} ({time.perf_counter() - t:.0f} s)"
    )
    return res


def runtime_figures(checkpoint: str, out: Path, episodes: int, seed: int) -> dict:
    from lgtc.deploy.runtime import DeployConfig, deploy_task
    from lgtc.eval.policy import load_networks

    export_dir = _ensure_export(checkpoint, out)
    env_cfg, _ = deploy_task(DeployConfig(checkpoint), load_networks(checkpoint).cfg.env)
    ref = _batched(checkpoint, env_cfg, episodes, seed, cbf=False)
    ref_cbf = _batched(checkpoint, env_cfg, episodes, seed, cbf=True)
    print(
        f"[runtime] batched on seeds {seed}..{seed + episodes - 1}: lgtc eval "
        f"{ref['demand_satisfied']:.4f}, with the CBF filter {ref_cbf['demand_satisfied']:.4f}"
    )
    r0 = _deploy(checkpoint, out / "loss0", export_dir, episodes=episodes, seed=seed, gif=True)
    r20 = _deploy(checkpoint, out / "loss20", export_dir, episodes=episodes, seed=seed,
                  message_loss=0.2, gif=False)  # fmt: skip
    d0, d20 = r0["deploy-sim"]["demand_satisfied"], r20["deploy-sim"]["demand_satisfied"]
    first = json.loads((out / "loss0" / "sim.jsonl").read_text().splitlines()[0])
    assert first["ep"] == 0
    ep0 = [json.loads(x) for x in (out / "loss0" / "sim.jsonl").read_text().splitlines()]
    miss_ep0 = sum(1 for x in ep0 if x["ep"] == 0 and x["missed"])
    return {
        "runtime_over_batched_loss0": round(d0 / ref["demand_satisfied"], 4),
        "runtime_over_batched_loss20": round(d20 / ref["demand_satisfied"], 4),
        "runtime_over_batched_cbf_loss0": round(d0 / ref_cbf["demand_satisfied"], 4),
        "runtime_over_batched_cbf_loss20": round(d20 / ref_cbf["demand_satisfied"], 4),
        "demand_satisfied_batched": round(ref["demand_satisfied"], 4),
        "demand_satisfied_batched_cbf": round(ref_cbf["demand_satisfied"], 4),
        "demand_satisfied_runtime_loss0": round(d0, 4),
        "demand_satisfied_runtime_loss20": round(d20, 4),
        "runtime_episodes": episodes,
        "n_agents": env_cfg.n_agents,
        "deadline_misses_n10": miss_ep0 if env_cfg.n_agents == 10 else None,
        "deadline_misses_n10_all": r0["runtime"]["miss_ticks"],
        "deadline_misses_loss20_all": r20["runtime"]["miss_ticks"],
        "runtime_ticks": r0["runtime"]["ticks"],
        "setpoint_ms_p99_loss0": r0["runtime"]["setpoint_ms_p99"],
        "agent_cpu_ms_per_tick_p50": r0["runtime"]["agent_cpu_ms_per_tick_p50"],
        "stale_fraction_loss20": r20["runtime"]["stale_fraction"],
        "min_pairwise_distance_runtime": round(r0["runtime"]["min_pairwise_distance"], 4),
        "processes_left": r0["runtime"]["processes_left"] or r20["runtime"]["processes_left"],
    }


def kill_figures(checkpoint: str, out: Path, scenario: str, kill_s: float, duration_s: float,
                 seed: int, tag: str = "") -> dict:  # fmt: skip
    import numpy as np

    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.deploy.runtime import DeployConfig, deploy_task
    from lgtc.env import ResourceEnv
    from lgtc.eval.metrics import reallocation_time
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_steps
    from lgtc.experiments.discharge import pick_drained_agent

    export_dir = _ensure_export(checkpoint, out)
    nets = load_networks(checkpoint)
    dt = nets.cfg.env.dt
    steps, k = round(duration_s / dt), round(kill_s / dt)
    cfg = DeployConfig(checkpoint, scenario=scenario, steps=steps, seed=seed)
    env_cfg, scene = deploy_task(cfg, nets.cfg.env)
    probe = ResourceEnv(env_cfg, 1, seed=seed)
    if scene is not None:
        scene(probe, seed)
    pol = SafePolicy(nets.net_policy(), CBFFilter(CBFConfig.from_env(env_cfg)))
    run_steps(probe, pol, k)
    cpos, rad = probe.consumer_pos[0].numpy(), probe.radius[0].numpy()
    agent, rule = pick_drained_agent(probe.pos[0].numpy(), probe.active[0].numpy(), cpos, rad)
    # batched reference: the agent disabled at the kill tick
    c = int(np.linalg.norm(cpos - probe.pos[0, agent].numpy(), axis=-1).argmin())
    probe.disable(agent)
    cov: list[bool] = []

    def on_step(st) -> None:
        p, act = st.env.pos[0].numpy(), st.env.active[0].numpy()
        cov.append(bool(((np.linalg.norm(p - cpos[c], axis=-1) <= rad[c]) & act).any()))

    run_steps(probe, pol, steps - k, on_step)
    ref = reallocation_time(cov, 0, dt, max(1, round(1.0 / dt)))
    print(f"[kill{tag}] probe: agent {agent} ({rule}) at {kill_s} s; batched reallocation {ref}")
    res = _deploy(checkpoint, out / f"kill{tag}", export_dir, scenario=scenario, steps=steps,
                  seed=seed, fault=(f"kill:{agent}@{kill_s}s",), gif=True)  # fmt: skip
    kill = res["runtime"]["kill"]
    print(f"[kill{tag}] {kill}")
    return {
        f"reallocation_s_after_kill{tag}": kill.get("reallocation_s"),
        f"reallocation_s_after_kill{tag}_batched": ref,
        f"kill{tag}": {**kill, "rule": rule, "scenario": scenario, "duration_s": duration_s},
        f"kill{tag}_deadline_miss_ticks": res["runtime"]["miss_ticks"],
        f"kill{tag}_demand_satisfied": round(res["deploy-sim"]["demand_satisfied"], 4),
    }


def quadrotor_figures(checkpoint: str, out: Path, episodes: int, seed: int, on_miss: str) -> dict:
    export_dir = _ensure_export(checkpoint, out)
    from lgtc.control.cbf import CBFConfig

    base = out / "loss0" / "results.json"
    if (
        base.is_file()
        and json.loads(base.read_text())["config"]["episodes"] == episodes
        and json.loads(base.read_text())["config"]["on_miss"] == on_miss
    ):
        ri = json.loads(base.read_text())
    else:
        ri = _deploy(checkpoint, out / "integrator", export_dir, episodes=episodes, seed=seed, gif=False, on_miss=on_miss)  # fmt: skip
    rq = _deploy(checkpoint, out / "quadrotor", export_dir, episodes=episodes, seed=seed,
                 dynamics="quadrotor", gif=True, on_miss=on_miss)  # fmt: skip
    di, dq = ri["deploy-sim"]["demand_satisfied"], rq["deploy-sim"]["demand_satisfied"]
    return {
        "quadrotor_over_integrator": round(dq / di, 4),
        "demand_satisfied_quadrotor": round(dq, 4),
        "demand_satisfied_integrator": round(di, 4),
        "min_pairwise_distance_quadrotor": round(rq["runtime"]["min_pairwise_distance"], 4),
        "min_pairwise_distance_integrator": round(ri["runtime"]["min_pairwise_distance"], 4),
        "collisions_quadrotor": rq["deploy-sim"]["collisions"],
        "collisions_integrator": ri["deploy-sim"]["collisions"],
        "quadrotor_deadline_miss_ticks": rq["runtime"]["miss_ticks"],
        "quadrotor_episodes": episodes,
        "safe_distance": CBFConfig().safe_distance,
        "cbf_lag_margin": rq["config"]["cbf_lag_margin"],
        "quadrotor_on_miss": on_miss,
    }


def _pick_two(checkpoint: str, seed: int, kill_s: float, steps: int):
    """The training task's scene at ``kill_s`` in the batched simulator (with the filter):
    the kill rule's agent, then the rule's agent with that one out; the env there and the
    policy (to go on with)."""
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.deploy.runtime import DeployConfig, deploy_task
    from lgtc.env import ResourceEnv
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_steps
    from lgtc.experiments.discharge import pick_drained_agent

    nets = load_networks(checkpoint)
    env_cfg, _ = deploy_task(DeployConfig(checkpoint, steps=steps, seed=seed), nets.cfg.env)
    pol = SafePolicy(nets.net_policy(), CBFFilter(CBFConfig.from_env(env_cfg)))
    probe = ResourceEnv(env_cfg, 1, seed=seed)
    run_steps(probe, pol, round(kill_s / env_cfg.dt))
    cpos, rad = probe.consumer_pos[0].numpy(), probe.radius[0].numpy()
    act = probe.active[0].numpy().copy()
    a, _ = pick_drained_agent(probe.pos[0].numpy(), act, cpos, rad)
    act[a] = False
    b, _ = pick_drained_agent(probe.pos[0].numpy(), act, cpos, rad)
    return (a, b), probe, pol


def fault_figures(checkpoint: str, out: Path, episodes: int, seed: int, kill_s: float,
                  duration_s: float, stall_s: float) -> dict:  # fmt: skip
    """Two agents killed at once against the batched run with both disabled at that tick;
    bursty loss; a 1 s stall (see the module docstring)."""
    from lgtc.deploy.runtime import DeployConfig, deploy_task
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_steps

    export_dir = _ensure_export(checkpoint, out)
    steps = round(duration_s / 0.05)
    (a, b), ref, pol = _pick_two(checkpoint, seed, kill_s, steps)
    ref.disable(a)
    ref.disable(b)
    run_steps(ref, pol, steps - round(kill_s / ref.cfg.dt))
    ds_ref = float(ref.demand_satisfied()[0])
    r2 = _deploy(checkpoint, out / "kill2", export_dir, steps=steps, seed=seed, gif=False,
                 fault=(f"kill:{a}@{kill_s}s", f"kill:{b}@{kill_s}s"))  # fmt: skip
    ds2 = r2["deploy-sim"]["demand_satisfied"]
    print(f"[faults] kill {a} and {b} at {kill_s} s: runtime {ds2:.4f}, batched {ds_ref:.4f}")
    env0, _ = deploy_task(DeployConfig(checkpoint), load_networks(checkpoint).cfg.env)
    ref0 = _batched(checkpoint, env0, episodes, seed, cbf=False)
    ref0c = _batched(checkpoint, env0, episodes, seed, cbf=True)
    rb = _deploy(checkpoint, out / "burst30", export_dir, episodes=episodes, seed=seed, gif=False,
                 fault=("loss:0.3,burst=5",))  # fmt: skip
    dsb = rb["deploy-sim"]["demand_satisfied"]
    rs = _deploy(checkpoint, out / "stall", export_dir, steps=steps, seed=seed, gif=False,
                 fault=(f"stall:{a}@{kill_s}s+{stall_s}s",))  # fmt: skip
    st = rs["runtime"]["faults"][0]
    back = st.get("back_tick")
    return {
        "runtime_over_batched_kill2": round(ds2 / ds_ref, 4),
        "kill2": {
            "agents": [a, b],
            "time_s": kill_s,
            "duration_s": duration_s,
            "demand_satisfied_runtime": round(ds2, 4),
            "demand_satisfied_batched": round(ds_ref, 4),
            "deadline_miss_ticks": r2["runtime"]["miss_ticks"],
            "faults": r2["runtime"]["faults"],
        },
        "runtime_over_batched_burst30": round(dsb / ref0["demand_satisfied"], 4),
        "runtime_over_batched_cbf_burst30": round(dsb / ref0c["demand_satisfied"], 4),
        "demand_satisfied_runtime_burst30": round(dsb, 4),
        "messages_lost_burst30": rb["runtime"]["messages_lost"],
        "stale_fraction_burst30": rb["runtime"]["stale_fraction"],
        "deadline_misses_burst30": rb["runtime"]["deadline_misses"],
        "stall": {**st, "duration_s": stall_s},
        "stall_rejoined": [list(x) for x in rs["runtime"]["rejoined"][0]],
        "stall_back_after_s": None
        if back is None
        else round((back - st["tick"]) * 0.05 - stall_s, 3),
        "stall_deadline_misses_outside": rs["runtime"]["deadline_misses"],
        "stall_fault_misses": rs["runtime"]["fault_misses"],
        "stall_demand_satisfied": round(rs["deploy-sim"]["demand_satisfied"], 4),
    }


def scale_figures(checkpoint: str, out: Path, sizes: list[int], per_agent: float, seed: int,
                  steps: int) -> dict:  # fmt: skip
    """One process per agent on this machine at each N of ``sizes`` (M = ``per_agent`` N,
    at least 1): one ``steps``-tick episode, no faults, on the wall clock whatever
    ``--clock`` says (the point is the machine's limit): deadline-miss ticks, stale
    messages, set-point p99, agent CPU per tick, demand and colliding pair-steps."""
    export_dir = _ensure_export(checkpoint, out)
    rows = []
    for n in sizes:
        m = max(1, int(n * per_agent + 1e-9))
        r = _deploy(checkpoint, out / f"scale-n{n}", export_dir, n_agents=n, n_consumers=m,
                    steps=steps, seed=seed, gif=False, clock="wall")  # fmt: skip
        COLLISIONS.pop(f"scale-n{n}")  # not a fault run: its collisions are in its row
        rt, sim = r["runtime"], r["deploy-sim"]
        rows.append({
            "n_agents": n, "n_consumers": m, "ticks": rt["ticks"],
            "miss_ticks": rt["miss_ticks"], "deadline_misses": rt["deadline_misses"],
            "stale_fraction": rt["stale_fraction"], "setpoint_ms_p99": rt["setpoint_ms_p99"],
            "agent_cpu_ms_per_tick_p50": rt["agent_cpu_ms_per_tick_p50"],
            "demand_satisfied": round(sim["demand_satisfied"], 4),
            "colliding_pair_steps": float(sum(sim["per_episode"]["collisions"])),
            "processes_left": rt["processes_left"],
        })  # fmt: skip
    clean = [row["n_agents"] for row in rows if row["miss_ticks"] == 0]
    return {
        "deploy_scale": rows,
        "deploy_scale_max_agents_no_miss": max(clean) if clean else None,
        "deploy_scale_misses_n50": next(
            (row["miss_ticks"] for row in rows if row["n_agents"] == 50), None
        ),
    }


def _ensure_export(checkpoint: str, out: Path) -> Path:
    from lgtc.configio import to_dict
    from lgtc.deploy.export import MANIFEST, export_policy
    from lgtc.eval.policy import load_networks

    d = out / "export"
    if not (d / MANIFEST).is_file():
        nets = load_networks(checkpoint)
        export_policy(nets.policy, nets.cfg.env, d, squash=nets.cfg.spec.squash,
                      config=to_dict(nets.cfg), source=nets.path)  # fmt: skip
    return d


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="docs/results/checkpoints/default",
                    help="run or checkpoint directory (default: the recommended checkpoint)")  # fmt: skip
    ap.add_argument("--out", default=None, help="output directory (default: a temporary one)")
    ap.add_argument("--summary", default=None, help="also write the JSON line to this file")
    ap.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    ap.add_argument("--episodes", type=int, default=10, help="parity episodes")
    ap.add_argument("--reps", type=int, default=500, help="ticks per timing round")
    ap.add_argument("--rounds", type=int, default=5, help="timing rounds (min of medians)")
    ap.add_argument("--runtime-episodes", type=int, default=3, help="deploy sim episodes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first runtime episode")
    ap.add_argument("--kill-s", type=float, default=5.0, help="kill time (s), task")
    ap.add_argument("--kill-duration-s", type=float, default=15.0, help="kill episode (s)")
    ap.add_argument("--kill-s-discharge", type=float, default=15.0, help="kill time, discharge")
    ap.add_argument("--kill-duration-s-discharge", type=float, default=35.0)
    ap.add_argument("--stall-s", type=float, default=1.0, help="stall duration (s)")
    ap.add_argument("--quadrotor-episodes", type=int, default=10)
    ap.add_argument("--presence-episodes", type=int, default=10)
    ap.add_argument("--scale-agents", type=int, nargs="+", default=[10, 15, 20, 30, 50],
                    help="the scale part's team sizes N (one process per agent)")  # fmt: skip
    ap.add_argument("--scale-consumers-per-agent", type=float, default=0.25,
                    help="the scale part's M / N")  # fmt: skip
    ap.add_argument("--scale-steps", type=int, default=200, help="the scale part's ticks")
    ap.add_argument("--merge", action="store_true",
                    help="update the --summary file's figures instead of replacing the file")  # fmt: skip
    ap.add_argument(
        "--on-miss",
        default="stop",
        choices=("hold", "stop"),
        help="every deploy sim run's rule for a missed set-point",
    )
    ap.add_argument(
        "--clock",
        default="wall",
        choices=("wall", "tick"),
        help="every deploy sim run's clock: 'wall' (the runtime's timing on this machine) or "
        "'tick' (deadlines in ticks: the protocol's fidelity whatever the machine's load)",
    )
    args = ap.parse_args()
    ON_MISS[0], CLOCK[0] = args.on_miss, args.clock
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lgtc-deploy-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"checkpoint": str(args.checkpoint), "out": str(out)}
    load0 = round(os.getloadavg()[0], 2)
    a, ck = args, args.checkpoint
    jobs = {
        "export": lambda: export_figures(ck, out, a.episodes, a.reps, a.rounds),
        "presence": lambda: presence_figures(ck, out, a.presence_episodes, a.seed),
        "runtime": lambda: runtime_figures(ck, out, a.runtime_episodes, a.seed),
        "kill": lambda: {
            **kill_figures(ck, out, "task", a.kill_s, a.kill_duration_s, a.seed),
            **kill_figures(
                ck,
                out,
                "discharge",
                a.kill_s_discharge,
                a.kill_duration_s_discharge,
                a.seed,
                "_discharge",
            ),
        },
        "faults": lambda: fault_figures(
            ck, out, a.runtime_episodes, a.seed, a.kill_s, a.kill_duration_s, a.stall_s
        ),
        "quadrotor": lambda: quadrotor_figures(ck, out, a.quadrotor_episodes, a.seed, a.on_miss),
        "scale": lambda: scale_figures(
            ck, out, a.scale_agents, a.scale_consumers_per_agent, a.seed, a.scale_steps
        ),
    }
    timings = {}
    for part in PARTS:
        if part in args.parts:
            t, c, ch = time.perf_counter(), time.process_time(), _children_cpu()
            result.update(jobs[part]())
            timings[part] = {
                "wall_s": round(time.perf_counter() - t, 1),
                "cpu_s": round(time.process_time() - c, 1),
                "children_cpu_s": round(_children_cpu() - ch, 1),
            }
            print(f"[{part}] {timings[part]}")
    result["collisions_under_faults"] = COLLISIONS
    result["collisions_under_faults_total"] = sum(v["colliding_pair_steps"] for v in COLLISIONS.values())  # fmt: skip
    result["on_miss"], result["clock"] = args.on_miss, args.clock
    result["timings"] = timings
    result.update(
        cpu_count=os.cpu_count(), load_avg_1min_start=load0,
        load_avg_1min=round(os.getloadavg()[0], 2),
        torch=torch.__version__, python=sys.version.split()[0],
    )  # fmt: skip
    if args.summary:
        from lgtc.checkpoint import atomic_write_text

        written = result
        if args.merge and Path(args.summary).is_file():
            written = json.loads(Path(args.summary).read_text())
            merged = {**written.get("timings", {}), **timings}
            run_keys = ("checkpoint", "out", "on_miss", "clock", "timings", "cpu_count",
                        "load_avg_1min_start", "load_avg_1min", "torch", "python")  # fmt: skip
            written.setdefault("merged_runs", []).append(
                {"parts": args.parts, **{k: result[k] for k in run_keys if k != "timings"}}
            )
            written.update({k: v for k, v in result.items()
                            if k not in run_keys and k != "collisions_under_faults"})  # fmt: skip
            written["collisions_under_faults"] = {
                **written.get("collisions_under_faults", {}),
                **COLLISIONS,
            }
            written["collisions_under_faults_total"] = sum(
                v["colliding_pair_steps"] for v in written["collisions_under_faults"].values()
            )
            written["timings"] = merged
        atomic_write_text(args.summary, json.dumps(written, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
