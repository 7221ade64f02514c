"""``DeployConfig``: one ``lgtc deploy sim`` run (every field is a flag), and its task."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Annotated

import tyro

from lgtc.deploy.faults import parse_faults
from lgtc.validation import is_int, is_number, requirer

SCENARIOS = ("task", "discharge")
ON_MISS = ("hold", "stop")
DYNAMICS = ("integrator", "quadrotor")
CLOCKS = ("wall", "tick")
METHODS = ("network", "auction")
_require = requirer("DeployConfig")


@dataclass(frozen=True)
class DeployConfig:
    """A ``deploy sim`` run."""

    checkpoint: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="CHECKPOINT")] = (
        "docs/results/checkpoints/default"  # lgtc.checkpoint.RECOMMENDED (torch-free here)
    )
    """Run or checkpoint directory of the policy (with --method auction: of the task);
    default: the recommended policy."""
    method: str = "network"
    """What each agent process runs: 'network', the checkpoint's policy exported as ONNX;
    'auction', the consensus auction (lgtc.control.auction, AuctionConfig's defaults) over the
    same messages, P control to the won consumer, the same CBF filter (docs/deploy.md §2)."""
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
    """Probability that an agent-to-agent message is lost, independently (emulated at the
    receiver); the same as --fault loss:P."""
    latency_ms: float = 0.0
    """Emulated one-way latency of the agent-to-agent messages (ms)."""
    fault: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """Faults, repeatable: kill:A@Ts (SIGKILL agent A's process at T s), stall:A@Ts+Ds
    (SIGSTOP at T, SIGCONT at T + D), rejoin:A@Ts[+Ds] (restart A's process at T; with +Ds
    the fresh one starts D s after the kill), loss:P[,burst=L] (message loss P, in bursts of
    mean length L messages). A landed agent whose process is back rejoins the team."""
    cbf: bool = True
    """Filter each agent's command with the local CBF (own and neighbours' positions; with
    quadrotor dynamics their stopping points, docs/deploy.md §4)."""
    cbf_lag_margin: float = 0.02
    """With quadrotor dynamics: added to the safety distance the filter keeps between the
    stopping points (m), for what the first-order velocity-loop model leaves out."""
    exchange_ms: float = 20.0
    """Deadline of the neighbour exchange within a tick (ms after its start); the rest of the
    50 ms is left to the step graph and the filter of every agent sharing the CPU."""
    max_stale_ticks: int = 2
    """A lost message is replaced by the sender's last one up to this age (ticks), then the
    sender is dropped from S."""
    setpoint_timeout_s: float = 0.5
    """An agent without a set-point on time for this long is landed (disabled)."""
    on_miss: str = "stop"
    """A set-point that misses the deadline: 'stop' (command 0: it satisfies every CBF row
    while the pair is safe, so the filter's guarantee survives the miss, and a silent robot's
    neighbours keep avoiding it where it last was until it is landed; docs/deploy.md §2), or
    'hold' the robot's last one (a Crazyflie commander's behaviour: a dead agent's robot
    drifts on at its last velocity until it is landed)."""
    rejoin_after_s: float = 1.0
    """A landed agent whose process is back is let in again no sooner than this after it was
    landed (a slow agent on a starved CPU would otherwise land and rejoin every half second,
    and each change re-solves the assignment)."""
    gif: bool = True
    """Write OUT/episode.gif of the first episode."""
    startup_timeout_s: float = 180.0
    """How long to wait for every agent process to be up."""
    clock: str = "wall"
    """'wall': every deadline and timeout on the wall clock (a robot's run; the benchmark's).
    'tick': the simulator's time is t dt (ticks follow each other as soon as the running agents
    have answered): the set-point timeout and the rejoin hold-off are
    counted in ticks, a running agent's set-point is waited for (up to tick_guard_s), a
    restarted or resumed process until it is heard from, and each agent waits for its neighbours'
    messages up to tick_exchange_ms from its tick's start; what happens in which tick no
    longer depends on the machine's speed (the tests' clock; docs/deploy.md §2)."""
    tick_guard_s: float = 60.0
    """'tick' clock: the longest wait for a running agent's set-point or a restart (then a
    miss, as on the wall clock)."""
    tick_exchange_ms: float = 500.0
    """'tick' clock: the agents' exchange deadline (ms after the tick's start)."""

    def __post_init__(self) -> None:
        _require(self.scenario in SCENARIOS, "scenario", f"one of {SCENARIOS}", self.scenario)
        _require(self.dynamics in DYNAMICS, "dynamics", f"one of {DYNAMICS}", self.dynamics)
        _require(self.clock in CLOCKS, "clock", f"one of {CLOCKS}", self.clock)
        _require(self.method in METHODS, "method", f"one of {METHODS}", self.method)
        _require(self.on_miss in ON_MISS, "on_miss", f"one of {ON_MISS}", self.on_miss)
        _require(is_int(self.episodes) and self.episodes >= 1, "episodes", "an integer >= 1", self.episodes)  # fmt: skip
        _require(is_int(self.seed), "seed", "an integer", self.seed)
        for name in ("steps", "n_agents", "n_consumers"):
            v = getattr(self, name)
            _require(v is None or (is_int(v) and v >= 1), name, "None or an integer >= 1", v)
        _require(
            is_number(self.message_loss) and 0 <= self.message_loss < 1,
            "message_loss", "a number in [0, 1)", self.message_loss,
        )  # fmt: skip
        for name in ("latency_ms", "exchange_ms", "setpoint_timeout_s", "startup_timeout_s",
                     "cbf_lag_margin", "rejoin_after_s", "tick_guard_s", "tick_exchange_ms"):  # fmt: skip
            v = getattr(self, name)
            _require(is_number(v) and v >= 0, name, "a finite number >= 0", v)
        _require(is_int(self.max_stale_ticks) and self.max_stale_ticks >= 0, "max_stale_ticks", "an integer >= 0", self.max_stale_ticks)  # fmt: skip
        _require(isinstance(self.fault, tuple), "fault", "a tuple of fault specs", self.fault)
        procs, loss = parse_faults(self.fault)
        if loss is not None:
            _require(self.message_loss == 0, "message_loss", "0 with a loss: fault (give one of them)", self.message_loss)  # fmt: skip
        if procs:
            _require(self.episodes == 1, "episodes", "1 with a kill:, stall: or rejoin: fault (a process fault is an event of one episode)", self.episodes)  # fmt: skip

    @property
    def process_faults(self):
        """The kill, stall and rejoin faults, by time."""
        return parse_faults(self.fault)[0]

    @property
    def loss(self) -> tuple[float, float | None]:
        """``(rate, mean burst length or None)`` of the message loss."""
        loss = parse_faults(self.fault)[1]
        return (self.message_loss, None) if loss is None else (loss.rate, loss.burst)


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
