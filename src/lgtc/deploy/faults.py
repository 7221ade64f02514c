"""Faults of a ``deploy sim`` run as objects (``--fault SPEC``, repeatable; docs/deploy.md §2).

``SPEC`` is one of

- ``kill:A@Ts``: SIGKILL agent A's process T seconds into the episode (it stays dead unless a
  later ``rejoin:A`` restarts it);
- ``stall:A@Ts+Ds``: SIGSTOP agent A's process at T, SIGCONT at T + D (the process freezes,
  Zenoh threads included, as a robot whose radio or computer hangs);
- ``rejoin:A@Ts`` or ``rejoin:A@Ts+Ds``: restart agent A's process at T (SIGKILL if it still
  runs, then a fresh one: no state, no messages); with ``+Ds`` the fresh one starts D seconds
  after the kill (a reboot's downtime);
- ``loss:P`` or ``loss:P,burst=L``: every agent-to-agent message is lost with probability P,
  independently (``loss:P``) or in bursts of mean length L messages (a two-state
  Gilbert-Elliott chain per link, ``GilbertElliott``).

An agent the runtime landed (no set-point for ``setpoint_timeout_s``) whose process is alive
again (a stall ended, a restart came up) rejoins the team: it announces itself, the simulator
re-enables it, and its neighbours take it into ``S`` from its next message on.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

ACCEPTED = "kill:A@Ts, stall:A@Ts+Ds, rejoin:A@Ts[+Ds] or loss:P[,burst=L]"
_NUM = r"(\d+(?:\.\d*)?|\.\d+)"
_AT = re.compile(rf"^(\d+)@{_NUM}s?$")
_STALL = re.compile(rf"^(\d+)@{_NUM}s?\+{_NUM}s?$")
_LOSS = re.compile(rf"^{_NUM}(?:,burst={_NUM})?$")


@dataclass(frozen=True)
class ProcessFault:
    """A fault acting on one agent's process at ``at_s`` seconds into the episode."""

    agent: int
    at_s: float

    def actions(self) -> list[tuple[float, str]]:
        """``(seconds, action)``: ``kill``, ``stop`` or ``restart`` starts the fault; ``cont``
        and ``start`` (a fresh process after a kill) bring the process back."""
        raise NotImplementedError

    @property
    def end_s(self) -> float | None:
        """When the process is back (None: never)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Kill(ProcessFault):
    def actions(self) -> list[tuple[float, str]]:
        return [(self.at_s, "kill")]

    @property
    def end_s(self) -> float | None:
        return None


@dataclass(frozen=True)
class Stall(ProcessFault):
    duration_s: float = 0.0

    def actions(self) -> list[tuple[float, str]]:
        return [(self.at_s, "stop"), (self.at_s + self.duration_s, "cont")]

    @property
    def end_s(self) -> float | None:
        return self.at_s + self.duration_s


@dataclass(frozen=True)
class Rejoin(ProcessFault):
    down_s: float = 0.0
    """Seconds between the kill and the fresh process's start."""

    def actions(self) -> list[tuple[float, str]]:
        if self.down_s == 0:
            return [(self.at_s, "restart")]
        return [(self.at_s, "kill"), (self.at_s + self.down_s, "start")]

    @property
    def end_s(self) -> float | None:
        return self.at_s + self.down_s


@dataclass(frozen=True)
class Loss:
    """Message loss on every agent-to-agent link (emulated at the receiver)."""

    rate: float
    burst: float | None = None
    """Mean burst length in messages; None: independent losses."""


Fault = Kill | Stall | Rejoin | Loss


def _bad(spec: str, why: str = "") -> ValueError:
    extra = f" ({why})" if why else ""
    return ValueError(f"fault={spec!r} is invalid{extra}: accepted values are {ACCEPTED}")


def parse_fault(spec: str) -> Fault:
    """One ``--fault`` spec -> its fault object (see the module docstring)."""
    if not isinstance(spec, str) or ":" not in spec:
        raise _bad(spec)
    kind, arg = spec.split(":", 1)
    if kind == "kill" or (kind == "rejoin" and "+" not in arg):
        m = _AT.match(arg)
        if not m:
            raise _bad(spec)
        cls = Kill if kind == "kill" else Rejoin
        return cls(int(m[1]), float(m[2]))
    if kind == "rejoin":
        m = _STALL.match(arg)
        if not m:
            raise _bad(spec)
        return Rejoin(int(m[1]), float(m[2]), float(m[3]))
    if kind == "stall":
        m = _STALL.match(arg)
        if not m:
            raise _bad(spec)
        if float(m[3]) <= 0:
            raise _bad(spec, "the stall must last > 0 s")
        return Stall(int(m[1]), float(m[2]), float(m[3]))
    if kind == "loss":
        m = _LOSS.match(arg)
        if not m:
            raise _bad(spec)
        rate = float(m[1])
        if not 0 <= rate < 1:
            raise _bad(spec, "P must be in [0, 1)")
        burst = None if m[2] is None else float(m[2])
        if burst is not None:
            lo = max(1.0, rate / (1 - rate))
            if burst < lo:
                raise _bad(spec, f"burst must be >= max(1, P / (1 - P)) = {lo:g}")
        return Loss(rate, burst)
    raise _bad(spec)


def parse_faults(specs: tuple[str, ...]) -> tuple[list[ProcessFault], Loss | None]:
    """All ``--fault`` specs: the process faults sorted by time, and the loss (at most one)."""
    procs, losses = [], []
    for s in specs:
        f = parse_fault(s)
        (losses if isinstance(f, Loss) else procs).append(f)
    if len(losses) > 1:
        raise ValueError(
            f"fault={list(specs)!r} is invalid: accepted values hold at most one loss:"
        )
    return sorted(procs, key=lambda f: f.at_s), (losses[0] if losses else None)


class GilbertElliott:
    """Two-state loss chain of one link: in the good state nothing is lost, in the bad state
    everything; per message the chain moves good -> bad with probability ``q`` and bad ->
    good with ``r = 1 / burst`` (bursts are geometric with mean ``burst`` messages). The
    stationary bad probability ``q / (q + r)`` is the loss rate ``P``, so ``q = P / (burst
    (1 - P))`` (a probability when ``burst >= P / (1 - P)``); ``burst = 1 / (1 - P)`` is
    independent loss. The first message draws the state from the stationary distribution."""

    def __init__(self, rate: float, burst: float, rng: np.random.Generator) -> None:
        self.rate, self.r = rate, 1.0 / burst
        self.q = rate / (burst * (1.0 - rate)) if rate > 0 else 0.0
        self.rng = rng
        self.bad: bool | None = None

    def lost(self) -> bool:
        """Advance the chain by one message; whether this message is lost."""
        u = self.rng.random()
        if self.bad is None:
            self.bad = u < self.rate
        elif self.bad:
            self.bad = u >= self.r
        else:
            self.bad = u < self.q
        return self.bad
