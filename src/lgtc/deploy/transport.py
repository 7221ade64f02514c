"""The runtime's transport: Eclipse Zenoh sessions on loopback, key expressions and the wire
format of the three kinds of samples (docs/deploy.md).

Zenoh runs peer to peer without a router. Every process of a run listens on its own
``tcp/127.0.0.1:PORT`` and connects to the simulator's endpoint; gossip scouting (on, the
peers' own loopback locators only, no multihop) then gives the peers a direct link to each
other, and multicast scouting is off. So on one host nothing is sent outside 127.0.0.0/8
(``zenoh_config`` refuses a non-loopback endpoint unless ``allow_lan``).

Keys (``<run>`` is a per-run id, so concurrent runs do not hear each other):

- ``lgtc/<run>/obs/<i>``  simulator -> agent i: the tick and agent i's observation;
- ``lgtc/<run>/msg/<j>``  agent j -> every agent: its message of a tick and round (each
  receiver keeps only senders within C, the radio range);
- ``lgtc/<run>/beacon``   simulator (the consumers) -> every agent: each consumer's coverage
  and presence count of a tick, for a network that reads them (``pack_beacon``; received
  through the same emulated loss and latency as the agents' messages);
- ``lgtc/<run>/cmd/<i>``  agent i -> simulator: its velocity set-point of a tick;
- ``lgtc/<run>/ready/<i>`` agent i is up; ``lgtc/<run>/stop``: the run is over.

Payloads are little-endian float64 vectors (``pack`` / ``unpack``): small, fixed layouts, no
pickle (nothing received is executed).
"""

from __future__ import annotations

import ipaddress
import json
import socket
from dataclasses import dataclass

import numpy as np

PREFIX = "lgtc"


def key(run: str, kind: str, index: int | None = None) -> str:
    """``lgtc/<run>/<kind>[/<index>]``."""
    return f"{PREFIX}/{run}/{kind}" + ("" if index is None else f"/{index}")


def index_of(key_expr: str) -> int:
    """The trailing agent index of a key."""
    return int(str(key_expr).rsplit("/", 1)[1])


def free_ports(count: int, host: str = "127.0.0.1") -> list[int]:
    """``count`` distinct TCP ports free on ``host`` now (bound then released; a run uses them
    right away)."""
    socks, ports = [], []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def _check_endpoint(ep: str, allow_lan: bool) -> None:
    proto, _, addr = ep.partition("/")
    host = addr.rsplit(":", 1)[0].strip("[]")
    if proto not in ("tcp", "udp") or not host:
        raise ValueError(f"endpoint {ep!r} is invalid: accepted values are tcp/HOST:PORT")
    if allow_lan:
        return
    try:
        loop = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loop = False
    if not loop:
        raise ValueError(
            f"endpoint {ep!r} is not a loopback address: accepted values are tcp/127.x.x.x:PORT "
            "(or tcp/[::1]:PORT) unless allow_lan=True"
        )


def zenoh_config(listen: list[str], connect: list[str], allow_lan: bool = False):
    """A peer-mode ``zenoh.Config``: listen on ``listen``, connect to ``connect``, multicast
    scouting off, gossip on (direct peer links, no multihop). Endpoints must be loopback
    unless ``allow_lan``."""
    import zenoh

    for ep in (*listen, *connect):
        _check_endpoint(ep, allow_lan)
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "true")
    c.insert_json5("scouting/gossip/multihop", "false")
    return c


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


# ----- payloads --------------------------------------------------------------------------------
def pack(*parts) -> bytes:
    """Concatenate numbers / arrays as one little-endian float64 vector."""
    flat = [np.asarray(p, dtype="<f8").ravel() for p in parts]
    return np.concatenate(flat).tobytes() if flat else b""


def unpack(payload: bytes) -> np.ndarray:
    return np.frombuffer(payload, dtype="<f8")


@dataclass(frozen=True)
class ObsSample:
    """What the simulator sends agent i at a tick (``pack_obs``)."""

    episode: int
    tick: int
    t_start: float
    """Wall-clock time (``time.time()``) the tick started; its deadline is ``t_start + dt``."""
    active: bool
    pos: np.ndarray
    supply: np.ndarray
    consumer_pos: np.ndarray
    consumer_demand: np.ndarray
    consumer_radius: np.ndarray
    vel: np.ndarray
    """[n] the robot's velocity estimate (the stopping-point filter's input)."""


def pack_obs(episode, tick, t_start, active, pos, supply, cpos, cdem, crad, vel=None) -> bytes:
    """``vel`` None: zeros."""
    M = len(crad)
    vel = np.zeros(len(pos)) if vel is None else vel
    return pack(episode, tick, t_start, float(active), M, pos, supply, cpos, cdem, crad, vel)


def unpack_obs(payload: bytes, n: int, K: int) -> ObsSample:
    v = unpack(payload)
    ep, tick, t0, act, M = v[:5]
    M = int(M)
    o = 5
    pos, o = v[o : o + n], o + n
    sup, o = v[o : o + K], o + K
    cpos, o = v[o : o + M * n].reshape(M, n), o + M * n
    cdem, o = v[o : o + M * K].reshape(M, K), o + M * K
    crad, o = v[o : o + M], o + M
    vel = v[o : o + n]
    return ObsSample(int(ep), int(tick), float(t0), bool(act > 0), pos, sup, cpos, cdem, crad, vel)


@dataclass(frozen=True)
class MsgSample:
    """An agent's message of a tick and round (``pack_msg``)."""

    episode: int
    tick: int
    round: int
    sender: int
    sent_at: float
    data: np.ndarray
    """[D] float64: the message graph's output ``[p, Psi, x]`` (float32 values, exact), an
    auction agent's ``[p, bid, winner, age]`` (integers, exact below 2^53) or a beacon."""
    vel: np.ndarray
    """[n] the sender's velocity estimate (float64; the stopping-point filter's input)."""


def pack_msg(episode, tick, rnd, sender, sent_at, data, vel=()) -> bytes:
    """``vel`` may be empty (a robot without a velocity estimate)."""
    vel = np.asarray(vel, dtype="<f8").ravel()
    return pack(episode, tick, rnd, sender, sent_at, len(vel), vel, data)


def unpack_msg(payload: bytes) -> MsgSample:
    v = unpack(payload)
    n = int(v[5])
    return MsgSample(int(v[0]), int(v[1]), int(v[2]), int(v[3]), float(v[4]),
                     v[6 + n :].copy(), v[6 : 6 + n].copy())  # fmt: skip


@dataclass(frozen=True)
class CmdSample:
    """An agent's velocity set-point of a tick (``pack_cmd``)."""

    episode: int
    tick: int
    u: np.ndarray


def pack_cmd(episode, tick, u) -> bytes:
    return pack(episode, tick, u)


def unpack_cmd(payload: bytes) -> CmdSample:
    v = unpack(payload)
    return CmdSample(int(v[0]), int(v[1]), v[2:].copy())


#: The sender index of the consumers' beacon in a ``MsgSample`` (no agent has it).
BEACON = -1


def pack_beacon(episode, tick, sent_at, demand0, supply, present) -> bytes:
    """The consumers' broadcasts of a tick as a ``MsgSample`` of sender ``BEACON``: data =
    ``[de0 [M, K], sp [M, K], n [M]]`` flattened (``Obs.consumer_demand0``, ``consumer_supply``,
    ``consumer_present``; a field the task does not observe is zeros)."""
    return pack_msg(episode, tick, 0, BEACON, sent_at, pack_floats(demand0, supply, present))


def pack_floats(*parts) -> np.ndarray:
    return np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])


def beacon_fields(data: np.ndarray, M: int, K: int) -> dict[str, np.ndarray]:
    """``{consumer_demand0 [M, K], consumer_supply [M, K], consumer_present [M]}`` (float32)
    of a beacon's data (``pack_beacon``)."""
    d = np.asarray(data, np.float32)
    if d.shape != (2 * M * K + M,):
        raise ValueError(f"a beacon of {d.shape[0]} floats: expected 2 M K + M = {2 * M * K + M}")
    return {
        "consumer_demand0": d[: M * K].reshape(M, K),
        "consumer_supply": d[M * K : 2 * M * K].reshape(M, K),
        "consumer_present": d[2 * M * K :],
    }
