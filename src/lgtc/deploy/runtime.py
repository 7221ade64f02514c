"""``lgtc deploy sim``: a decentralized run on one machine (docs/deploy.md).

One simulator process (this one: the environment with ``B = 1``, stepping at ``1 / dt`` =
20 Hz wall-clock, publishing each agent's observation, applying the velocity set-points) and
one OS process per agent (``lgtc.deploy.agent``: the exported policy in onnxruntime and the
local CBF filter), talking over Eclipse Zenoh on loopback (``lgtc.deploy.transport``).

Tick ``t`` of the simulator: at ``T_t = T_0 + t dt`` it publishes every agent's observation;
it then waits for the active agents' set-points of tick ``t`` until ``T_t + dt`` (the
deadline) and steps the environment as soon as all are in (or at the deadline). A set-point
that misses the deadline is a *deadline miss*; the robot then holds its last set-point (as a
Crazyflie's commander does). An agent with no set-point on time for ``setpoint_timeout_s``
is treated as landed: it is disabled (``ResourceEnv.disable``; it leaves the graph). Faults:
``message_loss`` and ``latency_ms`` (emulated by the receiving agents), ``kill_agent A@Ts``
(the agent's process gets SIGKILL at ``T`` seconds into the episode).

Results (``OUT/results.json``): the usual metrics of ``lgtc eval`` (return per agent, demand
satisfied, collisions, per episode) under ``deploy-sim``, plus the runtime's figures (deadline
misses, message ages, compute times), the minimum pairwise distance, and for a kill the
reallocation time of the killed agent's consumer. ``OUT/episode.gif`` shows the first
episode, ``OUT/agents/agent_<i>.jsonl`` the agents' per-tick logs and ``OUT/sim.jsonl`` the
simulator's.

Processes: the agents run in one process group of their own, with ``PR_SET_PDEATHSIG``
(Linux) so that they die with the supervisor; on exit (normal, error or interrupt) the
supervisor publishes ``stop``, waits, then terminates and kills the group.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from lgtc.checkpoint import atomic_write_text
from lgtc.validation import is_int, is_number, requirer

SCENARIOS = ("task", "discharge")
DYNAMICS = ("integrator", "quadrotor")
_require = requirer("DeployConfig")


def parse_kill(spec: str) -> tuple[int, float]:
    """``"A@T"`` or ``"A@Ts"`` -> ``(agent, seconds)``."""
    try:
        a, t = spec.split("@")
        agent, sec = int(a), float(t[:-1] if t.endswith("s") else t)
    except ValueError:
        raise ValueError(
            f"kill_agent={spec!r} is invalid: accepted values are AGENT@SECONDS, e.g. '3@50s'"
        ) from None
    if agent < 0 or not np.isfinite(sec) or sec < 0:
        raise ValueError(f"kill_agent={spec!r} is invalid: need an agent >= 0 and seconds >= 0")
    return agent, sec


@dataclass(frozen=True)
class DeployConfig:
    """A ``deploy sim`` run."""

    checkpoint: str
    """Run or checkpoint directory of the policy."""
    out: str = "deploy"
    """Output directory (results.json, episode.gif, logs, the export)."""
    export_dir: str | None = None
    """An existing ``lgtc export`` directory to run (default: export the checkpoint into
    ``OUT/export``)."""
    episodes: int = 1
    """Episodes, back to back (episode k uses seed + k, as ``lgtc eval --batch-size 1``)."""
    seed: int = 0
    """Seed of the first episode."""
    steps: int | None = None
    """Ticks per episode (default: the task's max_steps; the episode is then extended)."""
    n_agents: int | None = None
    """N (default: the training task's; 5 for the discharge scenario)."""
    n_consumers: int | None = None
    """M (default: the training task's; 3 for the discharge scenario)."""
    scenario: str = "task"
    """'task': the training task; 'discharge': the paper's hardware scenario (one persistent
    battery kind, lgtc.env.scenario.discharge_task, without the scripted drain)."""
    dynamics: str = "integrator"
    """'integrator': the environment's single integrator; 'quadrotor': MuJoCo rigid-body
    quadrotors of Crazyflie size with a velocity-tracking controller (lgtc.deploy.quadrotor)."""
    message_loss: float = 0.0
    """Probability that an agent-to-agent message is lost (emulated at the receiver)."""
    latency_ms: float = 0.0
    """Emulated one-way latency of the agent-to-agent messages (ms)."""
    kill_agent: str | None = None
    """'A@Ts': SIGKILL agent A's process T seconds into the (single) episode."""
    cbf: bool = True
    """Filter each agent's command with the local CBF (own and neighbours' positions)."""
    exchange_ms: float = 20.0
    """Deadline of the neighbour exchange within a tick (ms after its start); the rest of the
    50 ms is left to the step graph and the filter of every agent sharing the CPU."""
    max_stale_ticks: int = 2
    """A lost message is replaced by the sender's last one up to this age (ticks), then the
    sender is dropped from S."""
    setpoint_timeout_s: float = 0.5
    """An agent without a set-point on time for this long is landed (disabled)."""
    gif: bool = True
    """Write OUT/episode.gif of the first episode."""
    startup_timeout_s: float = 180.0
    """How long to wait for every agent process to be up."""

    def __post_init__(self) -> None:
        _require(self.scenario in SCENARIOS, "scenario", f"one of {SCENARIOS}", self.scenario)
        _require(self.dynamics in DYNAMICS, "dynamics", f"one of {DYNAMICS}", self.dynamics)
        _require(is_int(self.episodes) and self.episodes >= 1, "episodes", "an integer >= 1", self.episodes)  # fmt: skip
        _require(is_int(self.seed), "seed", "an integer", self.seed)
        for name in ("steps", "n_agents", "n_consumers"):
            v = getattr(self, name)
            _require(v is None or (is_int(v) and v >= 1), name, "None or an integer >= 1", v)
        _require(
            is_number(self.message_loss) and 0 <= self.message_loss < 1,
            "message_loss", "a number in [0, 1)", self.message_loss,
        )  # fmt: skip
        for name in ("latency_ms", "exchange_ms", "setpoint_timeout_s", "startup_timeout_s"):
            v = getattr(self, name)
            _require(is_number(v) and v >= 0, name, "a finite number >= 0", v)
        _require(is_int(self.max_stale_ticks) and self.max_stale_ticks >= 0, "max_stale_ticks", "an integer >= 0", self.max_stale_ticks)  # fmt: skip
        if self.kill_agent is not None:
            parse_kill(self.kill_agent)
            _require(self.episodes == 1, "episodes", "1 with kill_agent (a killed process does not come back)", self.episodes)  # fmt: skip


# ----- the task -----------------------------------------------------------------------------------
def deploy_task(cfg: DeployConfig, train_env):
    """The ``EnvConfig`` of the run and a scene builder ``(env, seed) -> None`` (or None)."""
    from lgtc.env.scenario import battery_kind_of, discharge_scene, discharge_task

    if cfg.scenario == "discharge":
        N = 5 if cfg.n_agents is None else cfg.n_agents
        M = 3 if cfg.n_consumers is None else cfg.n_consumers
        battery = battery_kind_of(train_env, None)
        steps = train_env.max_steps if cfg.steps is None else cfg.steps
        env_cfg = discharge_task(train_env, N, M, steps, battery, None)

        def scene(env, seed: int) -> None:
            env.set_scene(discharge_scene(env.cfg, seed, battery, 1.0, 0.6))

        return env_cfg, scene
    kw = {}
    for name in ("n_agents", "n_consumers"):
        if getattr(cfg, name) is not None:
            kw[name] = getattr(cfg, name)
    if cfg.steps is not None:
        kw["max_steps"] = cfg.steps
    return (replace(train_env, **kw) if kw else train_env), None


# ----- processes ------------------------------------------------------------------------------------
def _preexec(pgid_box: list[int]) -> Callable[[], None]:
    def fn() -> None:  # runs in the child between fork and exec
        os.setpgid(0, pgid_box[0])
        if sys.platform.startswith("linux"):
            import ctypes

            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG

    return fn


class AgentProcesses:
    """The agent processes of a run, in one process group; ``close`` leaves none running."""

    def __init__(self, spec_path: Path, n: int, log_dir: Path) -> None:
        self.procs: list[subprocess.Popen] = []
        self.pgid = 0
        self.killed: set[int] = set()
        box = [0]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        log_dir.mkdir(parents=True, exist_ok=True)
        try:
            for i in range(n):
                err = open(log_dir / f"agent_{i}.stderr", "w")  # noqa: SIM115 (closed in close)
                p = subprocess.Popen(
                    [sys.executable, "-m", "lgtc.deploy.agent", str(spec_path), str(i)],
                    stdin=subprocess.DEVNULL, stdout=err, stderr=subprocess.STDOUT, env=env,
                    preexec_fn=_preexec(box), close_fds=True,
                )  # fmt: skip
                err.close()
                if i == 0:
                    self.pgid = box[0] = p.pid
                self.procs.append(p)
        except BaseException:
            self.close(0.0)
            raise

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def kill(self, i: int) -> None:
        """SIGKILL agent ``i``'s process (the fault ``kill_agent``)."""
        self.killed.add(i)
        self.procs[i].send_signal(signal.SIGKILL)

    def dead(self) -> list[int]:
        """Agents whose process exited (killed ones included)."""
        return [i for i, p in enumerate(self.procs) if p.poll() is not None]

    def close(self, grace_s: float = 5.0) -> list[int | None]:
        """Wait ``grace_s`` for the processes to exit, then SIGTERM and SIGKILL the group.
        Returns the exit codes."""
        end = time.monotonic() + grace_s
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, end - time.monotonic()))
        for sig, wait in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 5.0)):
            alive = [p for p in self.procs if p.poll() is None]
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


# ----- the simulator ----------------------------------------------------------------------------------
class _Cmds:
    """The set-points received by the simulator."""

    def __init__(self, n: int, dim: int) -> None:
        from lgtc.deploy.transport import unpack_cmd

        self._unpack = unpack_cmd
        self.cond = threading.Condition()
        self.latest: dict[int, tuple[int, int, np.ndarray, float]] = {}
        self.ready: set[int] = set()
        self.n, self.dim = n, dim

    def on_cmd(self, sample) -> None:
        from lgtc.deploy.transport import index_of

        i = index_of(sample.key_expr)
        c = self._unpack(sample.payload.to_bytes())
        with self.cond:
            prev = self.latest.get(i)
            if prev is None or (c.episode, c.tick) >= (prev[0], prev[1]):
                self.latest[i] = (c.episode, c.tick, c.u[: self.dim], time.time())
            self.cond.notify_all()

    def on_ready(self, sample) -> None:
        from lgtc.deploy.transport import index_of

        with self.cond:
            self.ready.add(index_of(sample.key_expr))
            self.cond.notify_all()

    def wait(self, episode: int, tick: int, agents: list[int], deadline: float) -> dict[int, float]:
        """Wait until each of ``agents`` has a set-point of (episode, tick) or ``deadline``;
        ``{agent: arrival time}`` of those that made it."""
        with self.cond:
            while True:
                got = {i: v[3] for i, v in self.latest.items() if (v[0], v[1]) == (episode, tick)}
                left = deadline - time.time()
                if set(agents) <= set(got) or left <= 0:
                    return {i: t for i, t in got.items() if t <= deadline}
                self.cond.wait(min(left, 0.05))


def _sleep_until(t: float) -> None:
    while True:
        left = t - time.time()
        if left <= 0:
            return
        time.sleep(min(left, 0.002) if left < 0.004 else left - 0.002)


@dataclass
class EpisodeLog:
    """What the simulator measured in one episode."""

    seed: int
    demand_satisfied: float = 0.0
    return_per_agent: float = 0.0
    collisions: int = 0
    min_pairwise_distance: float = float("inf")
    deadline_misses: int = 0
    """Agent-ticks whose set-point was not in by the deadline (killed agents excluded)."""
    miss_ticks: int = 0
    """Ticks in which some (not killed) agent missed the deadline."""
    killed_misses: int = 0
    disabled_by_timeout: tuple = ()
    publish_late_ms_max: float = 0.0
    """Largest lateness of the simulator's own observation publication."""
    kill: dict | None = None


def _consumer_at(pos: np.ndarray, cpos: np.ndarray, radius: np.ndarray) -> int:
    d = np.linalg.norm(cpos - pos[None], axis=-1)
    inside = d <= radius
    return int(np.where(inside, d, np.inf).argmin()) if inside.any() else -1


def simulate(
    cfg: DeployConfig,
    env_cfg,
    scene,
    session,
    run: str,
    procs: AgentProcesses,
    manifest: dict,
    out: Path,
    dynamics_factory=None,
) -> tuple[list[EpisodeLog], list]:
    """The simulator loop over ``cfg.episodes`` episodes (see the module docstring). Returns
    the episode logs and the first episode's snapshots (for the GIF)."""
    import zenoh

    from lgtc.deploy.transport import key, pack_obs
    from lgtc.env import ResourceEnv
    from lgtc.env.render import Snapshot
    from lgtc.eval.metrics import reallocation_time

    N, n, dt = env_cfg.n_agents, env_cfg.dim, env_cfg.dt
    cmds = _Cmds(N, n)
    subs = [
        session.declare_subscriber(key(run, "cmd", "*"), cmds.on_cmd),  # type: ignore[arg-type]
        session.declare_subscriber(key(run, "ready", "*"), cmds.on_ready),  # type: ignore[arg-type]
    ]
    prio = zenoh.Priority.REAL_TIME
    pubs = [session.declare_publisher(key(run, "obs", i), express=True, priority=prio) for i in range(N)]  # fmt: skip
    t_wait = time.monotonic() + cfg.startup_timeout_s
    with cmds.cond:
        while len(cmds.ready) < N:
            dead = procs.dead()
            if dead:
                raise RuntimeError(f"agent process(es) {dead} exited during start-up (see {out / 'agents'})")  # fmt: skip
            if time.monotonic() > t_wait:
                raise TimeoutError(f"only agents {sorted(cmds.ready)} of {N} came up in {cfg.startup_timeout_s} s")  # fmt: skip
            cmds.cond.wait(0.1)
    time.sleep(0.5)  # let the late subscriptions propagate between the peers
    kill = parse_kill(cfg.kill_agent) if cfg.kill_agent else None
    if kill is not None and kill[0] >= N:
        raise ValueError(f"kill_agent={cfg.kill_agent!r} is invalid: agent must be in [0, {N})")
    logs, snaps = [], []
    # the simulated robots: the env steps with its single integrator, or the quadrotors fly
    sim_cfg = env_cfg if cfg.dynamics == "integrator" else replace(env_cfg, strict_actions=False, v_max=4 * env_cfg.v_max)  # fmt: skip
    steps = env_cfg.max_steps
    with open(out / "sim.jsonl", "w", buffering=1) as simlog:
        for ep in range(cfg.episodes):
            seed = cfg.seed + ep
            env = ResourceEnv(sim_cfg, batch_size=1, seed=seed)
            if scene is not None:
                scene(env, seed)
            dyn = None if dynamics_factory is None else dynamics_factory(env.pos[0].numpy())
            lg = EpisodeLog(seed=seed)
            ret = np.zeros(N)
            last_u = np.zeros((N, n))
            last_ok = np.full(N, time.time() + 1.0)  # grace for the first tick
            covered = []
            kc = None
            if ep == 0 and cfg.gif:
                snaps.append(Snapshot.from_env(env))
            t0 = time.time() + 0.3
            for t in range(steps):
                T = t0 + t * dt
                _sleep_until(T)
                if kill is not None and kc is None and t * dt >= kill[1]:
                    a = kill[0]
                    pos_k = env.pos[0, a].numpy()
                    c = _consumer_at(pos_k, env.consumer_pos[0].numpy(), env.radius[0].numpy())
                    procs.kill(a)
                    kc = {"agent": a, "tick": t, "time_s": t * dt, "consumer": c}
                late = time.time() - T
                lg.publish_late_ms_max = max(lg.publish_late_ms_max, 1e3 * late)
                o = env.observe()
                cp, cd, cr = (o.consumer_pos[0].numpy(), o.consumer_demand[0].numpy(), o.consumer_radius[0].numpy())  # fmt: skip
                act = env.active[0].numpy().copy()
                for i in range(N):
                    pubs[i].put(pack_obs(ep, t, T, act[i], o.agent_pos[0, i].numpy(), o.agent_supply[0, i].numpy(), cp, cd, cr))  # fmt: skip
                want = [i for i in range(N) if act[i]]
                got = cmds.wait(ep, t, want, T + dt)
                u = np.zeros((N, n))
                miss = []
                with cmds.cond:
                    for i in want:
                        if i in got:
                            last_u[i] = cmds.latest[i][2]
                            last_ok[i] = got[i]
                        else:
                            miss.append(i)
                        u[i] = last_u[i]
                real_miss = [i for i in miss if i not in procs.killed]
                lg.deadline_misses += len(real_miss)
                lg.miss_ticks += bool(real_miss)
                lg.killed_misses += len(miss) - len(real_miss)
                now = time.time()
                for i in miss:
                    if now - last_ok[i] > cfg.setpoint_timeout_s:
                        env.disable(i)
                        lg.disabled_by_timeout += (i,)
                if dyn is not None:
                    new_pos = dyn.advance(u, dt)
                    u_env = (torch.from_numpy(new_pos).to(env.pos.dtype) - env.pos[0]) / dt
                    u_env = u_env * env.active[0].unsqueeze(-1)
                else:
                    u_env = torch.from_numpy(u).to(env.pos.dtype)
                _, reward, _, _, info = env.step(u_env.unsqueeze(0))
                ret += reward[0].double().numpy()
                lg.collisions += int(info["collisions"][0])
                pa = env.pos[0].numpy()
                a_ = env.active[0].numpy()
                if a_.sum() >= 2:
                    d = np.linalg.norm(pa[:, None] - pa[None], axis=-1)
                    d[~(a_[:, None] & a_[None])] = np.inf
                    np.fill_diagonal(d, np.inf)
                    lg.min_pairwise_distance = min(lg.min_pairwise_distance, float(d.min()))
                if kill is not None:
                    cpos, rad = env.consumer_pos[0].numpy(), env.radius[0].numpy()
                    c = -1 if kc is None else kc["consumer"]
                    if c >= 0:
                        dd = np.linalg.norm(pa - cpos[c], axis=-1) <= rad[c]
                        ok = a_.copy()
                        ok[kc["agent"]] = False
                        covered.append(bool((dd & ok).any()))
                    else:
                        covered.append(False)
                if ep == 0 and cfg.gif and ((t + 1) % 2 == 0 or t + 1 == steps):
                    snaps.append(Snapshot.from_env(env))
                simlog.write(json.dumps({
                    "ep": ep, "tick": t, "late_ms": round(1e3 * late, 3),
                    "arrival_ms": {str(i): round(1e3 * (v - T), 3) for i, v in got.items()},
                    "missed": miss, "active": int(a_.sum()),
                    "pos": np.round(pa, 7).tolist(),
                    "demand_satisfied": round(float(info["demand_satisfied"][0]), 6),
                }) + "\n")  # fmt: skip
            lg.demand_satisfied = float(env.demand_satisfied()[0])
            lg.return_per_agent = float(ret.mean())
            if kill is not None:
                if kc is not None and kc["consumer"] >= 0:
                    k = kc["tick"]
                    cov = [False] * k + covered[k:]
                    kc["reallocation_s"] = reallocation_time(cov, k, dt, max(1, round(1.0 / dt)))
                lg.kill = kc
            logs.append(lg)
            time.sleep(0.2)
    for s in subs:
        s.undeclare()
    stop_pub = session.declare_publisher(key(run, "stop"))
    for _ in range(3):
        stop_pub.put(b"1")
        time.sleep(0.05)
    return logs, snaps


# ----- the run ------------------------------------------------------------------------------------------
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


def run_deploy(cfg: DeployConfig, on_running: Callable[[list[int]], None] | None = None) -> dict:
    """Run ``cfg`` (see the module docstring); ``on_running(pids)`` is called once every agent
    is up (tests inspect the processes there). Returns the results dict (also in
    ``OUT/results.json``)."""
    import zenoh

    from lgtc.configio import to_dict
    from lgtc.deploy.export import export_policy, load_manifest
    from lgtc.deploy.transport import endpoint, free_ports, zenoh_config
    from lgtc.eval.policy import load_networks

    torch.set_num_threads(1)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    nets = load_networks(cfg.checkpoint)
    env_cfg, scene = deploy_task(cfg, nets.cfg.env)
    if cfg.export_dir is not None:
        export_dir = Path(cfg.export_dir)
    else:
        export_dir = out / "export"
        export_policy(nets.policy, nets.cfg.env, export_dir, squash=nets.cfg.spec.squash,
                      config=to_dict(nets.cfg), source=nets.path)  # fmt: skip
    manifest = load_manifest(export_dir)
    _require(
        cfg.exchange_ms < 1e3 * env_cfg.dt, "exchange_ms",
        f"a number < the tick period {1e3 * env_cfg.dt:g} ms", cfg.exchange_ms,
    )  # fmt: skip
    N = env_cfg.n_agents
    run = uuid.uuid4().hex[:12]
    ports = free_ports(N + 1)
    sim_ep = endpoint(ports[0])
    cbf = None
    if cfg.cbf:
        from lgtc.control.cbf import CBFConfig

        cbf = asdict(CBFConfig.from_env(env_cfg))
    from lgtc.deploy.agent import AgentSpec

    log_dir = out / "agents"
    for old in log_dir.glob("agent_*.jsonl"):
        old.unlink()
    spec = AgentSpec(
        run=run, n_agents=N, export_dir=str(export_dir.resolve()),
        listen=tuple(endpoint(p) for p in ports[1:]), connect=(sim_ep,), dt=env_cfg.dt,
        comm_radius=env_cfg.comm_radius, exchange_ms=cfg.exchange_ms,
        max_stale_ticks=cfg.max_stale_ticks, loss=cfg.message_loss, latency_ms=cfg.latency_ms,
        seed=cfg.seed, cbf=cbf, log_dir=str(log_dir.resolve()),
    )  # fmt: skip
    spec_path = out / "agent_spec.json"
    atomic_write_text(spec_path, json.dumps(asdict(spec), indent=1))
    dyn_factory = None
    if cfg.dynamics == "quadrotor":
        from lgtc.deploy.quadrotor import QuadrotorTeam

        def dyn_factory(pos0):
            return QuadrotorTeam(pos0)

    session = zenoh.open(zenoh_config([sim_ep], []))
    procs = None
    codes: list = []
    t_start = time.time()
    old_term = None
    if threading.current_thread() is threading.main_thread():  # SIGTERM: clean up, then exit
        old_term = signal.signal(signal.SIGTERM, _raise_exit)
    try:
        procs = AgentProcesses(spec_path, N, log_dir)
        if on_running is not None:
            threading.Thread(target=_call_when_ready, args=(on_running, procs, log_dir, N), daemon=True).start()  # fmt: skip
        logs, snaps = simulate(cfg, env_cfg, scene, session, run, procs, manifest, out, dyn_factory)
    finally:
        if procs is not None:
            codes = procs.close()
        session.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    wall = time.time() - t_start
    left = group_alive(procs.pgid) if procs is not None else False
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
        "killed_agent_misses": sum(lg.killed_misses for lg in logs),
        "ticks": cfg.episodes * env_cfg.max_steps,
        "min_pairwise_distance": min(lg.min_pairwise_distance for lg in logs),
        "publish_late_ms_max": round(max(lg.publish_late_ms_max for lg in logs), 3),
        "disabled_by_timeout": [list(lg.disabled_by_timeout) for lg in logs],
        "exit_codes": codes,
        "processes_left": left,
        **_agent_stats(log_dir, N),
    }
    if logs[0].kill is not None:
        runtime["kill"] = logs[0].kill
    results = {
        "deploy-sim": metrics,
        "runtime": runtime,
        "episodes": [asdict(lg) for lg in logs],
        "config": asdict(cfg),
        "env": to_dict(env_cfg),
        "export_dir": str(export_dir),
    }
    if cfg.gif and snaps:
        from lgtc.env.render import write_episode

        write_episode(snaps, out / "episode.gif", fps=10, dpi=80)
        results["gif"] = str(out / "episode.gif")
    atomic_write_text(out / "results.json", json.dumps(results, indent=1, default=_json_default))
    return results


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
