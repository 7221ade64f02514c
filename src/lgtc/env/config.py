"""Frozen, validated configuration of the resource-allocation task (docs/semantics.md §1-3).

Every rule of docs/semantics.md §1-3 that has a value is a field here; derived sizes are
properties.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from lgtc.validation import is_number as _finite
from lgtc.validation import require as _require

INSTANTANEOUS = 0
PERSISTENT = 1
ASSIGN_TARGETS = ("assignment", "nearest")
#: Accepted ``EnvConfig.assign_solver`` values (as ``lgtc.assign.METHODS``).
ASSIGN_SOLVERS = ("exact", "scip", "bounded", "auto")
GLOBAL_SHARES = ("team", "own")
GLOBAL_SHAPES = ("linear", "squared")
SYNC_RULES = ("all_releasing", "share_present", "split_present")
#: Mid-episode event kinds and ``drain`` / ``loss`` target rules (``lgtc.env.events``).
EVENT_KINDS = ("drain", "loss", "loss2", "join", "demand")
EVENT_TARGETS = ("covering", "random")


@dataclass(frozen=True)
class RewardConfig:
    """Gains of the reward terms of docs/semantics.md §2 (paper §III.A). Every term is logged
    separately."""

    g_global: float = 1.0
    """Gain of rw_g: team-wide demand reduction sum_{l,m}(de(t-1) - de(t))."""
    g_sync: float = 0.02
    """rw_s: bonus per step when every consumer with outstanding demand has a releasing agent."""
    g_collision: float = 5.0
    """rw_ij gain: -g (eps^2 - |p_i - p_j|^2) for each neighbour closer than eps."""
    collision_margin: float = 0.0
    """rw_ij's reach beyond the collision distance: the penalty is -g (e^2 - |p_i - p_j|^2)
    for each neighbour closer than ``e = collision_eps (1 + margin)``; the collisions counted
    stay those closer than ``collision_eps``. 0: the paper's term (at the threshold it is 0,
    so the count's pairs just inside it cost almost nothing); > 0 makes a counted collision
    cost ``g (e^2 - eps^2)`` at least (docs/experiments/adaptation.md, one checkpoint across
    sizes)."""
    g_release: float = 1.0
    """rw_im: gain times the instantaneous quantity the agent released this step."""
    g_complete: float = 0.5
    """rw_rc: bonus to each contributor when an instantaneous demand becomes fully satisfied."""
    g_persist: float = 0.02
    """rw_is: fixed bonus per step while the agent satisfies a persistent demand."""
    g_assign: float = 1.0
    """rw_id gain on the squared-distance progress towards the assigned consumer (outside R)."""
    g_assign_inside: float = 0.02
    """rw_id: gamma_id > 0, paid per step while inside the assigned consumer's area."""
    g_boundary: float = 1.0
    """rw_b: penalty gain on the distance the commanded motion pushed past the arena boundary."""
    assign_target: str = "assignment"
    """Target of rw_id: 'assignment' (the Eq. QP optimum, paper) or 'nearest' (the nearest
    consumer still wanting a kind the agent carries, which its own observation shows;
    ``lgtc.env.targets``)."""
    global_share: str = "team"
    """rw_g: 'team' (every agent gets the team's demand reduction, paper) or 'own' (each agent
    gets the part of the reduction it made: its instantaneous release plus the change of its
    persistent delivery; the shares sum to the team's reduction, except that an agent disabled
    on a step, which gets no reward, is not paid its share)."""
    global_shape: str = "linear"
    """rw_g's measure of demand: 'linear' (the paper: sum_{m,l} de_ml(t-1) - de_ml(t)) or
    'squared' (sum_{m,l} (de_ml(t-1)^2 - de_ml(t)^2) / de0_ml: the same total once a demand is
    met, front-loaded on the first units a consumer receives, so serving an unserved consumer
    pays more than topping up a partly served one, as Eq. QP's squared relative shortfall
    does; docs/experiments/adaptation.md). 'squared' needs ``global_share='team'``."""

    sync_rule: str = "all_releasing"
    """rw_s: 'all_releasing' (the paper: g_sync to every agent on a step when every consumer with
    outstanding demand has an agent releasing at it) or 'share_present' (g_sync times the share
    of consumers that need nothing or have an active agent inside their area: Eq. QP's
    one-agent-per-consumer coverage, the adaptation suite's rule, paid per consumer) or
    'split_present' (the same coverage credited to the agents that hold it: each consumer with
    outstanding demand pays g_sync per step, split evenly among the active agents inside its
    area; an agent alone at such a consumer gets g_sync, one of n gets g_sync / n, so a
    redundant or empty agent gains by moving to a consumer nobody holds; docs/experiments/
    adaptation.md, fourth round)."""

    def __post_init__(self) -> None:
        _require(
            self.sync_rule in SYNC_RULES,
            "RewardConfig.sync_rule",
            f"one of {SYNC_RULES}",
            self.sync_rule,
        )
        _require(
            self.assign_target in ASSIGN_TARGETS,
            "RewardConfig.assign_target",
            f"one of {ASSIGN_TARGETS}",
            self.assign_target,
        )
        _require(
            self.global_share in GLOBAL_SHARES,
            "RewardConfig.global_share",
            f"one of {GLOBAL_SHARES}",
            self.global_share,
        )
        _require(
            self.global_shape in GLOBAL_SHAPES
            and not (self.global_shape == "squared" and self.global_share != "team"),
            "RewardConfig.global_shape",
            f"one of {GLOBAL_SHAPES} ('squared' only with global_share='team')",
            self.global_shape,
        )
        for name in self.__dataclass_fields__:
            if name in ("assign_target", "global_share", "global_shape", "sync_rule"):
                continue
            v = getattr(self, name)
            _require(
                isinstance(v, (int, float)) and math.isfinite(v) and v >= 0,
                f"RewardConfig.{name}",
                "a finite number >= 0",
                v,
            )
        _require(
            self.g_assign_inside > 0,
            "RewardConfig.g_assign_inside",
            "> 0 (gamma_id)",
            self.g_assign_inside,
        )


@dataclass(frozen=True)
class EnvConfig:
    """The batched multi-resource allocation task (docs/semantics.md §1). Defaults are the paper's
    where it gives them, else the documented [choice]s."""

    n_agents: int = 10
    """N, number of agents (N >= M)."""
    n_consumers: int = 4
    """M, number of consumers."""
    n_kinds: int = 4
    """K, number of resource kinds."""
    dim: int = 2
    """n, dimension of the arena Q = [-1, 1]^n (2 or 3)."""
    dt: float = 0.05
    """Integration step in seconds (20 Hz)."""
    v_max: float = 1.0
    """Maximum speed |u|_2 in units per second."""
    max_steps: int = 200
    """T, episode length in steps; its end is a truncation, not a termination."""
    strict_actions: bool = True
    """If True an action with |u| > v_max raises; if False it is scaled radially to v_max."""
    modes: tuple[int, ...] | None = None
    """Depletion mode per kind (0 instantaneous, 1 persistent); None: first K//2 instantaneous."""
    consumer_radius: float = 0.15
    """R_m, interaction radius of every consumer (lower end when randomized)."""
    consumer_radius_max: float | None = None
    """If set, R_m is drawn uniformly in [consumer_radius, consumer_radius_max] at reset."""
    kinds_per_consumer: int = 2
    """r_c, number of distinct kinds each consumer demands."""
    kinds_per_agent: int = 1
    """r_a, number of distinct kinds each agent carries."""
    demand_range: tuple[float, float] = (0.5, 1.0)
    """Uniform range of each non-zero demand quantity."""
    supply_range: tuple[float, float] = (0.3, 1.0)
    """Uniform range of each non-zero supply, before scaling to keep supply <= demand per kind."""
    comm_radius: float = 1.0
    """C, communication radius."""
    collision_eps: float = 0.1
    """eps < R: distance under which a pair is penalized and counted as a collision."""
    min_consumer_separation: float = 0.3
    """Consumers are placed at least this far apart at reset (rejection sampling, best effort)."""
    discharging: bool = False
    """Discharging variant: persistent supplies decay while delivered; empty agents are disabled."""
    discharge_rate: float = 0.0
    """Decay of a delivering persistent supply per second (discharging variant only)."""
    drain_events: tuple[tuple[int, int], ...] = ()
    """Scripted drains (step, agent): at that step the agent's persistent supplies drop to 0."""
    random_drain_prob: float = 0.0
    """Discharging variant: the probability that an episode has one random drain, at a step
    drawn uniformly in [T/4, 3T/4), of an agent drawn among those carrying a persistent kind
    (it lands: its consumer must be covered by another agent). 0: none (training on such
    episodes teaches reallocation; docs/design.md)."""
    assign_solver: str = "exact"
    """Assignment solver for rw_id (``lgtc.assign.solve_assignment``): 'exact' (branch and bound,
    proven optimal), 'scip' (PySCIPOpt reference), 'bounded' (heuristic with a proven gap, in
    ``assign_time_limit``) or 'auto' ('exact' up to ``assign_exact_max_agents`` active agents,
    'bounded' above: the same results as 'exact' at the paper's sizes, bit for bit; use it
    for large teams). The default stays 'exact': the stored run records and checkpoints say
    'exact', and ``experiments.compare`` treats another value as another setting."""
    assign_demand_floor: float = 0.01
    """Eq. QP sees demands floored at this value (``max(de_ml, floor)``), so bringing a kind a
    consumer does not demand costs ``so / floor`` in l2. The literal reading of Eq. (3) (skip the
    ``de_ml = 0`` terms, ``floor = 0``) makes such mismatches free, and its optimum then sends
    agents to consumers that do not want their kind (see docs/design.md)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Gains of the reward terms."""
    assign_exact_max_agents: int = 40
    """assign_solver='auto': the most active agents solved by 'exact' (larger: 'bounded')."""
    assign_time_limit: float = 0.5
    """Seconds per environment for the 'bounded' solver's lower bound (its heuristic always
    finishes); the gap to the bound is reported in ``ResourceEnv.assign_gap``."""
    assign_event_time_limit: float = 0.005
    """Seconds for the 'bounded' lower bound of a mid-episode reassignment (an event), which
    starts from the current assignment (local search from it) rather than from scratch."""
    assign_rel_gap: float = 1e-3
    """'bounded' stops improving its bound once the gap is at most this fraction of the
    objective."""
    comm_max_neighbors: int | None = None
    """At most this many neighbours per agent (its nearest within ``comm_radius``, ties to the
    lower index), as a radio tracking k peers; None: all within the radius (paper §II). Makes
    the graph sparse at large N (``lgtc.models.graph``: neighbour lists)."""
    event_kinds: tuple[str, ...] = ()
    """Mid-episode events (``lgtc.env.events``): each episode has, with probability
    ``event_prob``, one event of a kind drawn uniformly from this tuple ('drain', 'loss',
    'loss2', 'join', 'demand'; a kind listed twice is drawn twice as often). (): none, the
    default task (its random stream is unchanged)."""
    event_prob: float = 1.0
    """Probability that an episode has an event (with ``event_kinds`` non-empty)."""
    event_window: tuple[float, float] = (0.25, 0.75)
    """The event's step is drawn uniformly in ``[lo, hi) * max_steps`` (at least step 1)."""
    event_target: str = "covering"
    """Which agent a 'drain' / 'loss' takes: 'covering' (an agent alone inside a consumer's
    area first, so that the event uncovers it; the paper's rule) or 'random'."""
    observe_coverage: bool = False
    """Each consumer also broadcasts its initial demand ``de0_m`` and the persistent supply
    present inside its area (``Obs.consumer_demand0``, ``Obs.consumer_supply``): what an agent
    inside a covered consumer needs to tell whether it is needed there or redundant (issue
    21). False: the observation of the paper (its fields are None; the task is unchanged)."""
    observe_presence: bool = False
    """Each consumer also broadcasts how many active agents are inside its area
    (``Obs.consumer_present``, the env's ``at_consumer`` rule): whether a consumer is held at
    all, which its outstanding demand does not tell when the agents inside carry nothing it
    wants or release instantaneous kinds (docs/experiments/adaptation.md, fourth round). False:
    the field is None; the task is unchanged."""

    def __post_init__(self) -> None:
        self._check_sizes()
        self._check_geometry()
        self._check_modes_and_drains()
        _require(isinstance(self.reward, RewardConfig), "reward", "a RewardConfig", self.reward)
        self._check_events()
        _require(
            isinstance(self.observe_coverage, bool),
            "observe_coverage",
            "True or False",
            self.observe_coverage,
        )
        _require(
            isinstance(self.observe_presence, bool),
            "observe_presence",
            "True or False",
            self.observe_presence,
        )
        self._check_assign()

    def _check_sizes(self) -> None:
        ints = {
            "n_agents": (1, "an integer >= 1"),
            "n_consumers": (1, "an integer >= 1"),
            "n_kinds": (1, "an integer >= 1"),
            "max_steps": (1, "an integer >= 1"),
            "kinds_per_consumer": (1, "an integer >= 1"),
            "kinds_per_agent": (1, "an integer >= 1"),
        }
        for name, (lo, acc) in ints.items():
            v = getattr(self, name)
            _require(isinstance(v, int) and not isinstance(v, bool) and v >= lo, name, acc, v)
        _require(self.dim in (2, 3), "dim", "2 or 3", self.dim)
        _require(
            self.n_agents >= self.n_consumers,
            "n_agents",
            f">= n_consumers={self.n_consumers} (N >= M, else Eq. QP is infeasible)",
            self.n_agents,
        )
        _require(
            self.kinds_per_consumer <= self.n_kinds,
            "kinds_per_consumer",
            f"an integer in [1, n_kinds={self.n_kinds}]",
            self.kinds_per_consumer,
        )
        _require(
            self.kinds_per_agent <= self.n_kinds,
            "kinds_per_agent",
            f"an integer in [1, n_kinds={self.n_kinds}]",
            self.kinds_per_agent,
        )
        demanded = min(self.n_kinds, self.n_consumers * self.kinds_per_consumer)
        _require(
            self.n_agents * self.kinds_per_agent >= demanded,
            "n_agents",
            f">= {math.ceil(demanded / self.kinds_per_agent)} so that every demanded kind "
            "can be carried by some agent",
            self.n_agents,
        )

    def _check_geometry(self) -> None:
        pos = {
            "dt": self.dt,
            "v_max": self.v_max,
            "consumer_radius": self.consumer_radius,
            "comm_radius": self.comm_radius,
            "collision_eps": self.collision_eps,
        }
        for name, v in pos.items():
            _require(_finite(v) and v > 0, name, "a finite number > 0", v)
        _require(
            self.collision_eps < self.consumer_radius,
            "collision_eps",
            f"a number < consumer_radius={self.consumer_radius} (eps < R)",
            self.collision_eps,
        )
        if self.consumer_radius_max is not None:
            _require(
                _finite(self.consumer_radius_max)
                and self.consumer_radius_max >= self.consumer_radius,
                "consumer_radius_max",
                f"None or a finite number >= consumer_radius={self.consumer_radius}",
                self.consumer_radius_max,
            )
        for name in ("demand_range", "supply_range"):
            lo_hi = getattr(self, name)
            _require(
                isinstance(lo_hi, tuple)
                and len(lo_hi) == 2
                and all(_finite(x) for x in lo_hi)
                and 0 < lo_hi[0] <= lo_hi[1],
                name,
                "a pair (lo, hi) of finite numbers with 0 < lo <= hi",
                lo_hi,
            )
        _require(
            _finite(self.min_consumer_separation) and self.min_consumer_separation >= 0,
            "min_consumer_separation",
            "a finite number >= 0",
            self.min_consumer_separation,
        )

    def _check_modes_and_drains(self) -> None:
        if self.modes is not None:
            _require(
                isinstance(self.modes, tuple)
                and len(self.modes) == self.n_kinds
                and all(m in (INSTANTANEOUS, PERSISTENT) for m in self.modes),
                "modes",
                f"None or a tuple of n_kinds={self.n_kinds} values in {{0 (instantaneous), 1 (persistent)}}",
                self.modes,
            )
        _require(
            _finite(self.discharge_rate) and self.discharge_rate >= 0,
            "discharge_rate",
            "a finite number >= 0",
            self.discharge_rate,
        )
        _require(
            self.discharge_rate == 0 or self.discharging,
            "discharge_rate",
            "0 unless discharging=True",
            self.discharge_rate,
        )
        for ev in self.drain_events:
            _require(
                isinstance(ev, tuple)
                and len(ev) == 2
                and all(isinstance(x, int) for x in ev)
                and 0 <= ev[0] < self.max_steps
                and 0 <= ev[1] < self.n_agents,
                "drain_events",
                f"pairs (step in [0, {self.max_steps}), agent in [0, {self.n_agents}))",
                ev,
            )
        _require(
            _finite(self.random_drain_prob) and 0 <= self.random_drain_prob <= 1,
            "random_drain_prob",
            "a number in [0, 1]",
            self.random_drain_prob,
        )
        _require(
            self.random_drain_prob == 0 or self.discharging,
            "random_drain_prob",
            "0 unless discharging=True",
            self.random_drain_prob,
        )
        _require(
            not self.drain_events or self.discharging,
            "drain_events",
            "empty unless discharging=True",
            self.drain_events,
        )
        _require(
            _finite(self.assign_demand_floor) and self.assign_demand_floor >= 0,
            "assign_demand_floor",
            "a finite number >= 0 (0: the literal Eq. QP)",
            self.assign_demand_floor,
        )

    def _check_assign(self) -> None:
        _require(
            self.assign_solver in ASSIGN_SOLVERS,
            "assign_solver",
            " or ".join(repr(s) for s in ASSIGN_SOLVERS),
            self.assign_solver,
        )
        v = self.assign_exact_max_agents
        _require(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0,
            "assign_exact_max_agents",
            "an integer >= 0",
            v,
        )
        _require(
            _finite(self.assign_time_limit) and self.assign_time_limit > 0,
            "assign_time_limit",
            "a finite number of seconds > 0",
            self.assign_time_limit,
        )
        _require(
            _finite(self.assign_event_time_limit) and self.assign_event_time_limit > 0,
            "assign_event_time_limit",
            "a finite number of seconds > 0",
            self.assign_event_time_limit,
        )
        v = self.comm_max_neighbors
        _require(
            v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 1),
            "comm_max_neighbors",
            "None or an integer >= 1",
            v,
        )
        _require(
            _finite(self.assign_rel_gap) and self.assign_rel_gap >= 0,
            "assign_rel_gap",
            "a finite number >= 0",
            self.assign_rel_gap,
        )

    def _check_events(self) -> None:
        kinds = self.event_kinds
        _require(
            isinstance(kinds, tuple) and all(k in EVENT_KINDS for k in kinds),
            "event_kinds",
            f"a tuple of names in {EVENT_KINDS}",
            kinds,
        )
        need = 3 if "loss2" in kinds else 2
        _require(
            not kinds or self.n_agents >= need,
            "n_agents",
            f">= {need} with event_kinds={kinds}",
            self.n_agents,
        )
        _require(
            "demand" not in kinds or self.n_consumers >= 2,
            "n_consumers",
            ">= 2 with a 'demand' event (a consumer appears beside the others)",
            self.n_consumers,
        )
        _require(
            "drain" not in kinds or PERSISTENT in self.kind_modes,
            "event_kinds",
            "without 'drain' unless some kind is persistent (modes)",
            kinds,
        )
        _require(
            _finite(self.event_prob) and 0 <= self.event_prob <= 1,
            "event_prob",
            "a number in [0, 1]",
            self.event_prob,
        )
        w = self.event_window
        _require(
            isinstance(w, tuple) and len(w) == 2 and all(_finite(x) for x in w)
            and 0 < w[0] < w[1] <= 1,
            "event_window",
            "a pair (lo, hi) with 0 < lo < hi <= 1",
            w,
        )  # fmt: skip
        _require(
            self.event_target in EVENT_TARGETS,
            "event_target",
            f"one of {EVENT_TARGETS}",
            self.event_target,
        )

    @property
    def kind_modes(self) -> tuple[int, ...]:
        """Depletion mode of each kind (0 instantaneous, 1 persistent)."""
        if self.modes is not None:
            return self.modes
        half = self.n_kinds // 2
        return tuple(INSTANTANEOUS if k < half else PERSISTENT for k in range(self.n_kinds))

    @property
    def obs_dim(self) -> int:
        """Length of one agent's flat observation (see ``lgtc.env.obs.flatten_obs``)."""
        n, k, m = self.dim, self.n_kinds, self.n_consumers
        return n + k + m * (n + k + 1) + k
