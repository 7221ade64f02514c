"""The decentralized CBF filter's parameters (paper §V; docs/semantics.md), without torch: the
batched filter (``lgtc.control.cbf``) and one agent's NumPy filter on a robot
(``lgtc.deploy.local_cbf``) read the same ``CBFConfig``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from lgtc.validation import is_number, require

if TYPE_CHECKING:
    from lgtc.env.config import EnvConfig


def pruning_radius(gamma: float, v_max: float, safe_distance: float) -> float:
    """Distance beyond which a pair's CBF constraint holds for *every* admissible command.

    ``2 (p_i - p_j)^T (u_i - u_j) >= -2 x (2 v_max)`` for ``|u| <= v_max``; it is at least
    ``-gamma (x^2 - d_s^2)`` when ``gamma x^2 - 4 v_max x - gamma d_s^2 >= 0``, i.e. for
    ``x >= (4 v_max + sqrt(16 v_max^2 + 4 gamma^2 d_s^2)) / (2 gamma)``. The same radius holds
    for the decentralized half-constraint (half the relative speed, half of gamma). Dropping
    pairs farther apart than this leaves the feasible set unchanged (exact pruning).
    """
    return (4 * v_max + math.sqrt(16 * v_max**2 + 4 * gamma**2 * safe_distance**2)) / (2 * gamma)


@dataclass(frozen=True)
class CBFConfig:
    """Decentralized CBF filter. ``from_env`` copies ``v_max``, ``dt`` and ``comm_radius``."""

    safe_distance: float = 0.11
    """d_s: distance the filter keeps between agents; a bit above the env's collision_eps."""
    gamma: float = 10.0
    """CBF class-K gain (1/s); 0 < gamma * dt <= 1 is required for discrete-time safety."""
    v_max: float = 1.0
    """Speed limit |u|_2 <= v_max of the output."""
    dt: float = 0.05
    """Control period (s) of the single-integrator step the guarantee is stated for."""
    comm_radius: float = 1.0
    """C: neighbours are within C; must be >= pruning_radius so non-neighbours cannot matter."""
    arena: float | None = 1.0
    """Half-width of the arena [-arena, arena]^n kept by wall constraints; None: no walls."""
    tol: float = 1e-9
    """Relative feasibility tolerance of the exact enumeration."""
    max_chunk: int = 2_000_000
    """Largest candidates x constraints block evaluated at once (memory bound, not accuracy)."""

    def __post_init__(self) -> None:
        for name in ("safe_distance", "gamma", "v_max", "dt", "comm_radius", "tol"):
            v = getattr(self, name)
            require(is_number(v) and v > 0, f"CBFConfig.{name}", "a finite number > 0", v)
        require(
            self.gamma * self.dt <= 1,
            "CBFConfig.gamma",
            f"a number in (0, 1/dt = {1 / self.dt:g}] (gamma * dt <= 1)",
            self.gamma,
        )
        if self.arena is not None:
            require(
                is_number(self.arena) and self.arena > 0,
                "CBFConfig.arena",
                "None or a finite number > 0",
                self.arena,
            )
        require(
            isinstance(self.max_chunk, int) and self.max_chunk >= 1,
            "CBFConfig.max_chunk",
            "an integer >= 1",
            self.max_chunk,
        )
        r = self.pruning_radius
        require(
            self.comm_radius >= r,
            "CBFConfig.comm_radius",
            f">= {r:.4g}, the pruning radius for gamma={self.gamma}, v_max={self.v_max}, "
            f"safe_distance={self.safe_distance} (raise gamma or comm_radius)",
            self.comm_radius,
        )

    @property
    def pruning_radius(self) -> float:
        """Distance beyond which a neighbour's constraint can never be active."""
        return pruning_radius(self.gamma, self.v_max, self.safe_distance)

    @staticmethod
    def from_env(cfg: EnvConfig, **overrides: object) -> CBFConfig:
        """A filter config matching ``cfg``'s ``v_max``, ``dt`` and ``comm_radius``."""
        kw: dict = {"v_max": cfg.v_max, "dt": cfg.dt, "comm_radius": cfg.comm_radius}
        kw.update(overrides)
        return CBFConfig(**kw)
