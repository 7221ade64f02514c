"""The supervisor of ``lgtc deploy sim``: it exports the policy, starts one OS process per agent
(``lgtc.deploy.agent``) on free loopback ports, runs the simulator in this process, and
collects the results (docs/deploy.md §2).

Processes: the agents run in one process group of their own, with ``PR_SET_PDEATHSIG``
(Linux) so that they die with the supervisor; SIGTERM to the supervisor cleans up as an
interrupt does; on exit (normal, error or interrupt) the supervisor publishes ``stop``, waits,
then terminates and kills the group, restarted agents included.

Results (``OUT/results.json``): the usual metrics of ``lgtc eval`` (return per agent, demand
satisfied, collisions, per episode) under ``deploy-sim``, plus the runtime's figures (deadline
misses outside and inside the fault windows, message ages, compute times), the minimum
pairwise distance, the faults with the reallocation time of each lost agent's consumer, and
the agents that rejoined. ``OUT/episode.gif`` shows the first episode,
``OUT/agents/agent_<i>.jsonl`` the agents' per-tick logs and ``OUT/sim.jsonl`` the
simulator's.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from lgtc.checkpoint import atomic_write_text
from lgtc.deploy.config import DeployConfig, deploy_task
from lgtc.deploy.faults import Rejoin
from lgtc.threads import set_threads
from lgtc.validation import requirer

_require = requirer("DeployConfig")


def _preexec(pgid: int) -> Callable[[], None]:
    def fn() -> None:  # runs in the child between fork and exec
        os.setpgid(0, pgid)
        if sys.platform.startswith("linux"):
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG

    return fn


class AgentProcesses:
    """The agent processes of a run, in one process group; ``close`` leaves none running.

    ``spares[i]`` standby processes are started for agent ``i`` with the others (one per
    ``rejoin`` fault of ``i``): each imports the libraries, then waits; ``restart`` starts a
    spare instead of a new interpreter, so the libraries' import (seconds of CPU) does not land
    in the episode, where the running agents share this CPU with it."""

    def __init__(self, spec_path: Path, n: int, log_dir: Path, spares: dict[int, int] | None = None) -> None:  # fmt: skip
        self.spec_path, self.log_dir = spec_path, log_dir
        self.procs: list[subprocess.Popen] = []
        self.retired: list[subprocess.Popen] = []
        """Processes replaced by a restart."""
        self.spares: dict[int, list[subprocess.Popen]] = {}
        """Agent -> its standby processes not used yet."""
        self.pgid = 0
        self.stopped: set[int] = set()
        self.env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for i in range(n):
                p = self._spawn(i, "w")
                if i == 0:
                    self.pgid = p.pid
                self.procs.append(p)
            for i, k in sorted((spares or {}).items()):
                self.spares[i] = [self._spawn(i, "a", standby=True) for _ in range(k)]
        except BaseException:
            self.close(0.0)
            raise

    def _spawn(self, i: int, mode: str, standby: bool = False) -> subprocess.Popen:
        err = open(self.log_dir / f"agent_{i}.stderr", mode)  # noqa: SIM115 (closed below)
        try:
            return subprocess.Popen(
                [sys.executable, "-m", "lgtc.deploy.agent", str(self.spec_path), str(i)]
                + (["--standby"] if standby else []),
                stdin=subprocess.PIPE if standby else subprocess.DEVNULL, stdout=err,
                stderr=subprocess.STDOUT, env=self.env, preexec_fn=_preexec(self.pgid),
                close_fds=True,
            )  # fmt: skip
        finally:
            err.close()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def signal(self, i: int, sig: int) -> None:
        """Send ``sig`` to agent ``i``'s process (gone already: nothing)."""
        if sig == signal.SIGSTOP:
            self.stopped.add(i)
        elif sig == signal.SIGCONT:
            self.stopped.discard(i)
        with contextlib.suppress(ProcessLookupError):
            self.procs[i].send_signal(sig)

    def kill(self, i: int) -> None:
        """SIGKILL agent ``i``'s process (the fault ``kill``)."""
        self.signal(i, signal.SIGKILL)

    def restart(self, i: int) -> None:
        """A fresh process for agent ``i`` (the old one SIGKILLed first if it still runs): a
        spare of ``i`` told to go, or a new interpreter if none is left alive."""
        old = self.procs[i]
        self.kill(i)
        with contextlib.suppress(subprocess.TimeoutExpired):
            old.wait(5.0)
        self.retired.append(old)
        while self.spares.get(i):
            spare = self.spares[i].pop(0)
            try:
                spare.stdin.write(b"go\n")  # type: ignore[union-attr]
                spare.stdin.close()  # type: ignore[union-attr]
            except OSError:  # a broken pipe: it died waiting (reaped here; not a restart)
                spare.poll()
                continue
            self.procs[i] = spare
            return
        self.procs[i] = self._spawn(i, "a")

    def _unused_spares(self) -> list[subprocess.Popen]:
        """The spares never told to go, their pipes closed (so they exit 0)."""
        out = [p for ps in self.spares.values() for p in ps]
        for p in out:
            with contextlib.suppress(OSError):
                p.stdin.close()  # type: ignore[union-attr]
        return out

    def dead(self) -> list[int]:
        """Agents whose process exited (killed ones included)."""
        return [i for i, p in enumerate(self.procs) if p.poll() is not None]

    def close(self, grace_s: float = 5.0) -> list[int | None]:
        """Wait ``grace_s`` for the processes to exit, then SIGTERM and SIGKILL the group.
        Returns the exit codes (of each agent's last process)."""
        every = self.procs + self.retired + self._unused_spares()
        for i in sorted(self.stopped):  # a stalled process cannot exit
            self.signal(i, signal.SIGCONT)
        end = time.monotonic() + grace_s
        for p in every:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, end - time.monotonic()))
        for sig, wait in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 5.0)):
            alive = [p for p in every if p.poll() is None]
            if not alive:
                break
            with contextlib.suppress(ProcessLookupError, PermissionError):
                if self.pgid > 0:  # never 0: that would be the supervisor's own group
                    os.killpg(self.pgid, sig)
                else:
                    for p in alive:
                        p.send_signal(sig)
            for p in alive:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(wait)
        if self.pgid > 0:  # a grandchild left in the group would be an orphan: kill it too
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.pgid, signal.SIGKILL)
        return [p.returncode for p in self.procs]


def group_alive(pgid: int) -> bool:
    """Whether any process of group ``pgid`` is still running."""
    if not pgid:
        return False
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # members may be zombies awaiting reaping only by us: check /proc where it exists
    proc = Path("/proc")
    if not proc.is_dir():
        return True
    for d in proc.iterdir():
        if d.name.isdigit():
            try:
                st = (d / "stat").read_text()
            except OSError:
                continue
            fields = st.rsplit(")", 1)[1].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                return True
    return False


# ----- the run ------------------------------------------------------------------------------
def _agent_stats(log_dir: Path, N: int) -> dict:
    ages: dict[int, int] = {}
    compute, cmd_ms, missing, lost, ticks, errors, cpu = [], [], 0, 0, 0, [], []
    for i in range(N):
        p = log_dir / f"agent_{i}.jsonl"
        if not p.is_file():
            continue
        for line in p.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a killed agent's last line may be cut
            if "error" in r:
                errors.append(f"agent {i}: {r['error']}")
                continue
            ticks += 1
            for a in r["ages"]:
                ages[a] = ages.get(a, 0) + 1
            compute.append(r["compute_ms"])
            cpu.append(r.get("cpu_ms", 0.0))
            cmd_ms.append(r["cmd_ms"])
            missing += r["missing"]
            lost += r["lost"]

    def q(v, p):
        return round(float(np.percentile(v, p)), 3) if v else None

    used = sum(ages.values())
    return {
        "agent_ticks": ticks,
        "message_age_ticks": {str(k): v for k, v in sorted(ages.items())},
        "stale_fraction": round(1 - ages.get(0, 0) / used, 4) if used else 0.0,
        "messages_lost": lost,
        "messages_missing_at_deadline": missing,
        "compute_ms_p50": q(compute, 50), "compute_ms_p99": q(compute, 99),
        "setpoint_ms_p50": q(cmd_ms, 50), "setpoint_ms_p99": q(cmd_ms, 99),
        "setpoint_ms_max": round(max(cmd_ms), 3) if cmd_ms else None,
        "agent_cpu_ms_per_tick_p50": q(cpu, 50),
        "errors": errors,
    }  # fmt: skip


def _export(cfg: DeployConfig, nets, out: Path) -> Path:
    from lgtc.configio import to_dict
    from lgtc.deploy.export import export_policy

    if cfg.export_dir is not None:
        return Path(cfg.export_dir)
    if cfg.method == "auction":  # nothing to export: the agents run the auction
        return out
    export_dir = out / "export"
    export_policy(nets.policy, nets.cfg.env, export_dir, squash=nets.cfg.spec.squash,
                  config=to_dict(nets.cfg), source=nets.path)  # fmt: skip
    return export_dir


def agent_spec(cfg: DeployConfig, env_cfg, export_dir: Path, log_dir: Path, ports: list[int]):
    """The ``AgentSpec`` every agent process reads: endpoints, timing, loss, the filter."""
    from lgtc.deploy.agent import AgentSpec
    from lgtc.deploy.transport import endpoint

    cbf, tau = None, 0.0
    if cfg.cbf:
        from lgtc.control.cbf import CBFConfig

        kw: dict = {}
        if cfg.dynamics == "quadrotor":  # the stopping points' filter (docs/deploy.md §4)
            from lgtc.deploy.quadrotor import QuadrotorConfig

            tau = QuadrotorConfig().velocity_lag
            kw["safe_distance"] = CBFConfig().safe_distance + cfg.cbf_lag_margin
        c = CBFConfig.from_env(env_cfg, **kw)
        # neighbours are heard by position, the filter prunes by stopping point
        reach = c.pruning_radius + 2 * tau * c.v_max
        _require(env_cfg.comm_radius >= reach, "cbf_lag_margin", f"a margin whose pruning radius plus 2 tau v_max stays within C = {env_cfg.comm_radius:g} (it reaches {reach:.3g})", cfg.cbf_lag_margin)  # fmt: skip
        cbf = asdict(c)
    loss, burst = cfg.loss
    auction = task = None
    if cfg.method == "auction":
        from lgtc.control.auction import AuctionConfig

        # every agent of the team runs the same resolved rules (slots per kind from N, M, K)
        auction = asdict(
            AuctionConfig().resolved(env_cfg.n_agents, env_cfg.n_consumers, env_cfg.n_kinds)
        )
        task = {"dim": env_cfg.dim, "n_kinds": env_cfg.n_kinds, "n_consumers": env_cfg.n_consumers,
                "kind_modes": list(env_cfg.kind_modes), "v_max": env_cfg.v_max}  # fmt: skip
    return AgentSpec(
        run=uuid.uuid4().hex[:12], n_agents=env_cfg.n_agents,
        export_dir=str(export_dir.resolve()), listen=tuple(endpoint(p) for p in ports[1:]),
        connect=(endpoint(ports[0]),), dt=env_cfg.dt, comm_radius=env_cfg.comm_radius,
        exchange_ms=cfg.exchange_ms, max_stale_ticks=cfg.max_stale_ticks, loss=loss,
        loss_burst=burst, latency_ms=cfg.latency_ms, seed=cfg.seed, cbf=cbf, lag_tau=tau,
        log_dir=str(log_dir.resolve()),
        exchange_guard_ms=cfg.tick_exchange_ms if cfg.clock == "tick" else None,
        method=cfg.method, auction=auction, task=task,
        startup_timeout_s=cfg.startup_timeout_s + 60.0,
        silent_ticks=math.ceil(cfg.setpoint_timeout_s / env_cfg.dt) + 2 if cfg.on_miss == "stop" else 0,
    )  # fmt: skip


def _check_faults(cfg: DeployConfig, N: int) -> None:
    for f in cfg.process_faults:
        _require(f.agent < N, "fault", f"agents in [0, {N}) (N = {N})", cfg.fault)


def run_deploy(cfg: DeployConfig, on_running: Callable[[list[int]], None] | None = None) -> dict:
    """Run ``cfg`` (see the module docstring); ``on_running(pids)`` is called once every agent
    is up (tests inspect the processes there). Returns the results dict (also in
    ``OUT/results.json``)."""
    import zenoh

    from lgtc.deploy.transport import endpoint, free_ports, zenoh_config
    from lgtc.eval.policy import load_networks

    set_threads(1)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    nets = load_networks(cfg.checkpoint)
    env_cfg, scene = deploy_task(cfg, nets.cfg.env)
    N = env_cfg.n_agents
    _check_faults(cfg, N)
    _require(
        cfg.exchange_ms < 1e3 * env_cfg.dt, "exchange_ms",
        f"a number < the tick period {1e3 * env_cfg.dt:g} ms", cfg.exchange_ms,
    )  # fmt: skip
    export_dir = _export(cfg, nets, out)
    log_dir = out / "agents"
    for old in log_dir.glob("agent_*.jsonl"):
        old.unlink()
    ports = free_ports(N + 1)
    spec = agent_spec(cfg, env_cfg, export_dir, log_dir, ports)
    spec_path = out / "agent_spec.json"
    atomic_write_text(spec_path, json.dumps(asdict(spec), indent=1))
    session = zenoh.open(zenoh_config([endpoint(ports[0])], []))
    procs, codes, t_start, old_term = None, [], time.time(), None
    if threading.current_thread() is threading.main_thread():  # SIGTERM: clean up, then exit
        old_term = signal.signal(signal.SIGTERM, _raise_exit)
    try:
        spares: dict[int, int] = {}
        for f in cfg.process_faults:
            if isinstance(f, Rejoin):
                spares[f.agent] = spares.get(f.agent, 0) + 1
        procs = AgentProcesses(spec_path, N, log_dir, spares)
        if on_running is not None:
            threading.Thread(target=_call_when_ready, args=(on_running, procs, log_dir, N), daemon=True).start()  # fmt: skip
        metrics, snaps, faults = simulate(cfg, env_cfg, scene, session, spec.run, procs, out)
    finally:
        if procs is not None:
            codes = procs.close()
        session.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    left = group_alive(procs.pgid) if procs is not None else False
    runtime = {"exit_codes": codes, "processes_left": left,
               "restarted": len(procs.retired), **_agent_stats(log_dir, N)}  # fmt: skip
    results = _results(cfg, env_cfg, metrics, faults, runtime, time.time() - t_start)
    results["export_dir"] = str(export_dir)
    if cfg.gif and snaps:
        from lgtc.env.render import write_episode

        write_episode(snaps, out / "episode.gif", fps=10, dpi=80)
        results["gif"] = str(out / "episode.gif")
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=_json_default))
    return results


def simulate(cfg: DeployConfig, env_cfg, scene, session, run: str, procs, out: Path):
    """The simulator with its observers over ``cfg.episodes`` episodes, once every agent is
    up; ``(episode logs, the first episode's snapshots, the fault records)``. Publishes
    ``stop`` at the end."""
    from lgtc.deploy.observers import Animation, FaultInjector, Metrics, SimLog
    from lgtc.deploy.simulator import Commands, Simulator, wait_until_up
    from lgtc.deploy.transport import key

    N = env_cfg.n_agents
    cmds = Commands(N, env_cfg.dim)
    subs = [
        session.declare_subscriber(key(run, "cmd", "*"), cmds.on_cmd),  # type: ignore[arg-type]
        session.declare_subscriber(key(run, "ready", "*"), cmds.on_ready),  # type: ignore[arg-type]
    ]
    dyn = None
    if cfg.dynamics == "quadrotor":
        from lgtc.deploy.quadrotor import QuadrotorTeam

        dyn = QuadrotorTeam
    metrics, anim, inj = Metrics(), Animation(), FaultInjector(cfg.process_faults, procs)
    with open(out / "sim.jsonl", "w", buffering=1) as f:
        obs = [inj, metrics, SimLog(f)] + ([anim] if cfg.gif else [])
        sim = Simulator(cfg, env_cfg, scene, session, run, cmds, obs, dyn, inj.faulted, inj.running)
        wait_until_up(cmds, N, procs, cfg.startup_timeout_s, out)
        time.sleep(0.5)  # let the late subscriptions propagate between the peers
        sim.run_episodes()
    for s in subs:
        s.undeclare()
    stop_pub = session.declare_publisher(key(run, "stop"))
    for _ in range(3):
        stop_pub.put(b"1")
        time.sleep(0.05)
    return metrics.logs, anim.snaps, inj.records


def _results(cfg: DeployConfig, env_cfg, logs: list, faults: list, runtime: dict, wall: float) -> dict:  # fmt: skip
    from lgtc.configio import to_dict

    if logs:
        logs[0].faults = faults
        logs[0].kill = next((r for r in faults if r["fault"] == "kill"), None)
    per = {
        "return_per_agent": [lg.return_per_agent for lg in logs],
        "demand_satisfied": [lg.demand_satisfied for lg in logs],
        "collisions": [float(lg.collisions) for lg in logs],
    }
    metrics: dict = {}
    for k, v in per.items():
        metrics[k] = float(np.mean(v))
        metrics[f"{k}_std"] = float(np.std(v))
    metrics.update(episodes=cfg.episodes, steps=env_cfg.max_steps, wall_s=wall, per_episode=per)
    runtime = {
        "deadline_misses": sum(lg.deadline_misses for lg in logs),
        "miss_ticks": sum(lg.miss_ticks for lg in logs),
        "fault_misses": sum(lg.fault_misses for lg in logs),
        "ticks": cfg.episodes * env_cfg.max_steps,
        "min_pairwise_distance": min(lg.min_pairwise_distance for lg in logs),
        "publish_late_ms_max": round(max(lg.publish_late_ms_max for lg in logs), 3),
        "disabled_by_timeout": [list(lg.disabled_by_timeout) for lg in logs],
        "rejoined": [[list(x) for x in lg.rejoined] for lg in logs],
        "faults": faults,
        **runtime,
    }
    if logs and logs[0].kill is not None:
        runtime["kill"] = logs[0].kill
    return {
        "deploy-sim": metrics,
        "runtime": runtime,
        "episodes": [asdict(lg) for lg in logs],
        "config": asdict(cfg),
        "env": to_dict(env_cfg),
    }


def _raise_exit(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _call_when_ready(fn, procs: AgentProcesses, log_dir: Path, N: int) -> None:
    """Call ``fn(pids)`` once every agent has logged a tick (all are up and talking)."""
    end = time.monotonic() + 300
    while time.monotonic() < end:
        if all((log_dir / f"agent_{i}.jsonl").is_file() and (log_dir / f"agent_{i}.jsonl").stat().st_size > 0 for i in range(N)):  # fmt: skip
            fn(procs.pids)
            return
        time.sleep(0.05)
