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
- ``quadrotor_over_integrator``: demand satisfied of ``deploy sim --dynamics quadrotor``
  (MuJoCo Crazyflie-size quadrotors) over ``deploy sim`` with single integrators, same seeds,
  no faults; goal >= 0.9. With both runs' minimum pairwise distance.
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

PARTS = ("export", "runtime", "kill", "quadrotor")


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


def _batched(checkpoint: str, env_cfg, episodes: int, seed: int, cbf: bool) -> dict:
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_episodes

    pol = load_networks(checkpoint).net_policy()
    if cbf:
        pol = SafePolicy(pol, CBFFilter(CBFConfig.from_env(env_cfg)))
    return run_episodes(env_cfg, pol, episodes, seed, 1)


def _deploy(checkpoint: str, out: Path, export_dir: Path, **kw) -> dict:
    from lgtc.deploy.runtime import DeployConfig, run_deploy

    t = time.perf_counter()
    res = run_deploy(DeployConfig(checkpoint, out=str(out), export_dir=str(export_dir), **kw))
    r, m = res["runtime"], res["deploy-sim"]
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
                  seed=seed, kill_agent=f"{agent}@{kill_s}s", gif=True)  # fmt: skip
    kill = res["runtime"]["kill"]
    print(f"[kill{tag}] {kill}")
    return {
        f"reallocation_s_after_kill{tag}": kill.get("reallocation_s"),
        f"reallocation_s_after_kill{tag}_batched": ref,
        f"kill{tag}": {**kill, "rule": rule, "scenario": scenario, "duration_s": duration_s},
        f"kill{tag}_deadline_miss_ticks": res["runtime"]["miss_ticks"],
        f"kill{tag}_demand_satisfied": round(res["deploy-sim"]["demand_satisfied"], 4),
    }


def quadrotor_figures(checkpoint: str, out: Path, episodes: int, seed: int) -> dict:
    export_dir = _ensure_export(checkpoint, out)
    base = out / "loss0" / "results.json"
    if base.is_file() and json.loads(base.read_text())["config"]["episodes"] == episodes:
        ri = json.loads(base.read_text())
    else:
        ri = _deploy(checkpoint, out / "loss0", export_dir, episodes=episodes, seed=seed, gif=False)  # fmt: skip
    rq = _deploy(checkpoint, out / "quadrotor", export_dir, episodes=episodes, seed=seed,
                 dynamics="quadrotor", gif=True)  # fmt: skip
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="run or checkpoint directory")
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
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lgtc-deploy-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"checkpoint": str(args.checkpoint), "out": str(out)}
    load0 = round(os.getloadavg()[0], 2)
    if "export" in args.parts:
        result.update(export_figures(args.checkpoint, out, args.episodes, args.reps, args.rounds))
    if "runtime" in args.parts:
        result.update(runtime_figures(args.checkpoint, out, args.runtime_episodes, args.seed))
    if "kill" in args.parts:
        result.update(kill_figures(args.checkpoint, out, "task", args.kill_s, args.kill_duration_s, args.seed))  # fmt: skip
        result.update(kill_figures(args.checkpoint, out, "discharge", args.kill_s_discharge,
                                   args.kill_duration_s_discharge, args.seed, "_discharge"))  # fmt: skip
    if "quadrotor" in args.parts:
        result.update(quadrotor_figures(args.checkpoint, out, args.runtime_episodes, args.seed))
    result.update(
        cpu_count=os.cpu_count(), load_avg_1min_start=load0,
        load_avg_1min=round(os.getloadavg()[0], 2),
        torch=torch.__version__, python=sys.version.split()[0],
    )  # fmt: skip
    if args.summary:
        from lgtc.checkpoint import atomic_write_text

        atomic_write_text(args.summary, json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
