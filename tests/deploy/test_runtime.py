"""The decentralized runtime (``lgtc deploy sim``): real processes over Zenoh on loopback at
N = 4, short episodes; message loss, latency and an agent kill (docs/deploy.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import numpy as np
import pytest
import tyro

pytest.importorskip("onnxruntime")
pytest.importorskip("zenoh")

from lgtc.deploy.faults import Kill, Loss, Rejoin, Stall, parse_fault
from lgtc.deploy.runtime import DeployConfig, group_alive, run_deploy


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny trained LGTC-IPPO run (K = 2 kinds; deployed at N = 4)."""
    from lgtc.algos import PPOConfig, RunConfig, TrainConfig
    from lgtc.algos.runner import train
    from lgtc.env import EnvConfig
    from lgtc.models import ModelConfig

    run = tmp_path_factory.mktemp("ckpt") / "run"
    cfg = TrainConfig(
        env=EnvConfig(n_agents=4, n_consumers=2, n_kinds=2, max_steps=30, kinds_per_consumer=1),
        model=ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,)),
        run=RunConfig(total_steps=128, num_envs=4, iteration_steps=64),
        ppo=PPOConfig(batch_size=4, chunk_len=4, epochs=1),
        seed=1, run_dir=str(run), tensorboard=False, progress=False,
    )  # fmt: skip
    train(cfg)
    return str(run)


def _sockets(pid: int) -> list[tuple[str, str]]:
    """(local, remote) addresses of the inet sockets process ``pid`` holds (Linux /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            t = os.readlink(fd)
        except OSError:
            continue
        if t.startswith("socket:["):
            inodes.add(t[8:-1])
    out = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        p = Path(f"/proc/{pid}/net/{table}")
        if not p.exists():
            continue
        for line in p.read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                out.append((_addr(f[1]), _addr(f[2])))
    return out


def _addr(hexaddr: str) -> str:
    import ipaddress

    h, port = hexaddr.split(":")
    raw = bytes.fromhex(h)
    if len(raw) == 4:
        ip = ipaddress.IPv4Address(raw[::-1])
    else:  # /proc stores IPv6 as four little-endian words
        ip = ipaddress.IPv6Address(b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))
        if ip.ipv4_mapped:
            ip = ip.ipv4_mapped
    return f"{ip}:{int(port, 16)}"


def _loopback_or_unbound(addr: str) -> bool:
    import ipaddress

    host, port = addr.rsplit(":", 1)
    ip = ipaddress.ip_address(host)
    return ip.is_loopback or (ip.is_unspecified and port == "0")


def _env_cfg(res: dict):
    from lgtc.configio import from_dict
    from lgtc.env import EnvConfig

    return from_dict(EnvConfig, res["env"])


def _records(out: Path, i: int) -> list[dict]:
    return [json.loads(x) for x in (out / "agents" / f"agent_{i}.jsonl").read_text().splitlines()]


def test_four_agent_processes_run_talk_and_stop(checkpoint, tmp_path):
    """Processes start, exchange messages over loopback only, match the batched per-agent
    protocol, stop cleanly and leave nothing running; results JSON and GIF are written."""
    import torch

    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.eval.policy import load_networks
    from lgtc.eval.rollout import run_episodes

    seen: dict = {}

    def on_running(pids):
        seen["pids"] = pids
        seen["sockets"] = {pid: _sockets(pid) for pid in pids}

    out = tmp_path / "run"
    res = run_deploy(DeployConfig(checkpoint, out=str(out), steps=24, seed=5, clock="tick"), on_running)  # fmt: skip
    r = res["runtime"]
    assert r["exit_codes"] == [0, 0, 0, 0]
    assert not r["processes_left"]
    assert not group_alive(seen["pids"][0])  # the agents' group id is the first agent's pid
    assert not any(Path(f"/proc/{pid}").exists() for pid in seen["pids"])  # exited and reaped
    # every socket of every agent is on loopback (listening sockets bound to 127.0.0.1)
    socks = [s for v in seen["sockets"].values() for s in v]
    assert socks, "the agents hold sockets while running"
    bad = [s for s in socks if not (_loopback_or_unbound(s[0]) and _loopback_or_unbound(s[1]))]
    assert bad == []
    # they talked: every agent logged every tick and used neighbours' messages
    assert r["agent_ticks"] == 4 * 24
    assert sum(r["message_age_ticks"].values()) > 0
    assert r["messages_lost"] == 0
    assert (out / "episode.gif").stat().st_size > 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["deploy-sim"]["episodes"] == 1 and len(saved["deploy-sim"]["per_episode"]["demand_satisfied"]) == 1  # fmt: skip
    # the same episode in the batched simulator with the same filter
    nets = load_networks(checkpoint)
    env_cfg = nets.cfg.env.__class__(**{**nets.cfg.env.__dict__, "max_steps": 24})
    cbf = CBFFilter(CBFConfig.from_env(env_cfg))
    torch.set_num_threads(1)
    traj = []
    ref = run_episodes(env_cfg, SafePolicy(nets.net_policy(), cbf), 1, 5, 1,
                       on_step=lambda s: traj.append(s.env.pos[0].numpy().copy()))  # fmt: skip
    sim = [json.loads(x) for x in (out / "sim.jsonl").read_text().splitlines()]
    pos = np.array([s["pos"] for s in sim])
    assert pos.shape == (24, 4, 2) and np.abs(pos[-1] - pos[0]).max() > 0.05  # they moved
    got = res["deploy-sim"]["demand_satisfied"]
    if (
        r["deadline_misses"] == 0
        and r["stale_fraction"] == 0
        and r["messages_missing_at_deadline"] == 0
    ):
        # nothing was late: the decentralized run is the batched one up to float rounding
        assert np.abs(pos - np.array(traj)).max() < 1e-4
        assert got == pytest.approx(ref["demand_satisfied"], abs=1e-4)
    else:  # a loaded machine: late ticks change the trajectory; still a sane episode
        assert 0 <= got <= 1


def test_the_auction_runs_in_each_agent_process(checkpoint, tmp_path):
    """--method auction: every agent process runs its own AgentAuction over the Zenoh messages
    (its bid table in its message), P control, the local CBF filter. It serves demand with 0
    colliding pair-steps, and with nothing late it is the batched auction with the same
    filter (one auction per agent on the same inputs)."""
    from lgtc.control.auction_policy import AuctionPolicy
    from lgtc.control.cbf import CBFConfig, CBFFilter, SafePolicy
    from lgtc.eval.rollout import run_episodes

    out = tmp_path / "auction"
    res = run_deploy(DeployConfig(checkpoint, out=str(out), steps=60, seed=5, method="auction",
                                  clock="tick", gif=False))  # fmt: skip
    r = res["runtime"]
    _clean_exit(r)
    got = res["deploy-sim"]
    assert got["demand_satisfied"] > 0.05 and got["collisions"] == 0
    assert r["min_pairwise_distance"] >= 0.1  # the env's collision distance
    recs = [x for i in range(4) for x in _records(out, i)]
    assert {x["won"] for x in recs} - {-1} and all(x["beacon_age"] is not None for x in recs)
    assert sum(x["nbrs"] for x in recs) > 0 and r["messages_lost"] == 0
    env_cfg = _env_cfg(res)
    traj = []
    ref = run_episodes(env_cfg, SafePolicy(AuctionPolicy(env_cfg), CBFFilter(CBFConfig.from_env(env_cfg))),
                       1, 5, 1, on_step=lambda s: traj.append(s.env.pos[0].numpy().copy()))  # fmt: skip
    pos = np.array([s["pos"] for s in _sim(out)])
    if r["stale_fraction"] == 0 and r["messages_missing_at_deadline"] == 0:
        assert np.abs(pos - np.array(traj)).max() < 1e-4
        assert got["demand_satisfied"] == pytest.approx(ref["demand_satisfied"], abs=1e-4)


def test_message_loss_and_latency(checkpoint, tmp_path):
    out = tmp_path / "loss"
    cfg = DeployConfig(checkpoint, out=str(out), steps=24, message_loss=0.3, latency_ms=2.0,
                       max_stale_ticks=2, gif=False, seed=2, clock="tick", tick_exchange_ms=50.0)  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    assert r["exit_codes"] == [0, 0, 0, 0] and not r["processes_left"]
    recs = [x for i in range(4) for x in _records(out, i)]
    lost = sum(x["lost"] for x in recs)
    assert lost == r["messages_lost"] > 0
    # the drop rate of the messages received is about 0.3 (independent draws; the count of
    # messages an agent receives in its tick varies, on the wall clock a late agent skips ticks)
    received = sum(x["received"] for x in recs)
    assert received > 200  # of the 4 x 3 x 24 = 288 sent
    rate = lost / received
    assert 0.15 < rate < 0.45, rate
    ages = [a for x in recs for a in x["ages"]]
    assert max(ages) <= 2  # the lost-message rule: stale up to max_stale_ticks, then dropped
    assert any(a > 0 for a in ages)  # lost messages were replaced by stale ones
    assert r["stale_fraction"] > 0


def test_the_wall_clock_run(checkpoint, tmp_path):
    """The default clock (a robot's): the run ends cleanly with every tick simulated, however
    late the agents are on this machine (what is late is the benchmark's to measure)."""
    out = tmp_path / "wall"
    res = run_deploy(DeployConfig(checkpoint, out=str(out), steps=12, gif=False, seed=1))
    r = res["runtime"]
    assert r["exit_codes"] == [0, 0, 0, 0] and not r["processes_left"] and r["errors"] == []
    assert len(_sim(out)) == r["ticks"] == 12 and 0 < r["agent_ticks"] <= 4 * 12
    assert 0 <= res["deploy-sim"]["demand_satisfied"] <= 1


def _sim(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "sim.jsonl").read_text().splitlines()]


def _clean_exit(r: dict, killed: tuple[int, ...] = ()) -> None:
    """Every agent's last process exited 0 (-9 for the killed ones); none is left."""
    assert r["exit_codes"] == [-9 if i in killed else 0 for i in range(4)]
    assert not r["processes_left"]


def test_two_agents_killed_at_once_are_landed_and_dropped(checkpoint, tmp_path):
    out = tmp_path / "kill"
    cfg = DeployConfig(checkpoint, out=str(out), steps=40, fault=("kill:1@0.5s", "kill:2@0.5s"),
                       setpoint_timeout_s=0.3, max_stale_ticks=2, gif=False, seed=3,
                       clock="tick")  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    _clean_exit(r, killed=(1, 2))
    assert [(f["fault"], f["agent"], f["tick"]) for f in r["faults"]] == [("kill", 1, 10), ("kill", 2, 10)]  # fmt: skip
    assert r["kill"]["agent"] == 1 and r["kill"]["tick"] == 10
    assert sorted(r["disabled_by_timeout"][0]) == [1, 2] and r["rejoined"] == [[]]
    sim = _sim(out)
    off = next(s["tick"] for s in sim if s["active"] == 2)
    # landed at the first tick more than 0.3 s (the tick clock) after the last set-point (tick 9)
    assert off == 9 + round(0.3 / 0.05) + 1
    assert all(s["active"] == 2 for s in sim[off:])
    assert all(s["faulted"] == [1, 2] for s in sim[10:])  # a kill's window never ends
    # the killed agents' logs stop at the kill; the others stop waiting for them
    for k in (1, 2):
        assert max(x["tick"] for x in _records(out, k)) < 10
    for i in (0, 3):
        late = [x for x in _records(out, i) if x["tick"] >= 10 + 2 + 2]
        assert late and all(not {1, 2} & set(x["missing_ids"]) for x in late)
    assert r["fault_misses"] >= 2


def test_stalled_agent_is_landed_then_rejoins(checkpoint, tmp_path):
    """SIGSTOP for 0.8 s (longer than the 0.3 s set-point timeout): the agent is landed,
    then, its process running again, announces itself, is re-enabled and sends set-points;
    the other agents take it back into S."""
    out = tmp_path / "stall"
    # an exchange deadline that no load reaches: a late message is never taken for a lost one
    cfg = DeployConfig(checkpoint, out=str(out), steps=80, fault=("stall:2@0.5s+0.8s",),
                       setpoint_timeout_s=0.3, gif=False, seed=4, clock="tick",
                       tick_exchange_ms=2000.0)  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    _clean_exit(r)
    (f,) = r["faults"]
    assert (f["fault"], f["agent"], f["tick"]) == ("stall", 2, 10)
    assert r["disabled_by_timeout"] == [[2]]
    ((agent, tick),) = r["rejoined"][0]
    assert agent == 2 and 10 + 0.8 / 0.05 <= tick < 80
    assert tick <= f["back_tick"] < 80
    sim = _sim(out)
    assert sim[tick - 1]["active"] == 3 and all(s["active"] == 4 for s in sim[f["back_tick"] :])
    assert all(2 not in s["faulted"] for s in sim[f["back_tick"] + 1 :])
    recs = _records(out, 2)
    assert not [x for x in recs if 12 <= x["tick"] < 10 + 0.8 / 0.05]  # frozen: no tick logged
    assert max(x["tick"] for x in recs) == 79  # and back to the end
    # its neighbours drop it from S once its last message is too old, and use its messages
    # again once it is back
    others = [x for i in (0, 1, 3) for x in _records(out, i)]
    assert not [x for x in others if 10 + 2 < x["tick"] < tick and 2 in x["nbr_ids"]]
    assert [x for x in others if x["tick"] > f["back_tick"] and 2 in x["nbr_ids"]]


def test_restarted_agent_rejoins_the_team(checkpoint, tmp_path):
    """rejoin with a downtime: the agent's process is killed, and 1 s later (longer than the
    0.3 s set-point timeout, so it is landed) a fresh one (the supervisor's spare) loads the
    graphs while the agent is landed, then rejoins. On the tick clock the start-up takes no
    ticks and no running agent is landed, however loaded the machine: the rejoin is at the
    first tick 1 s (the hold-off) after the landing."""
    out = tmp_path / "rejoin"
    cfg = DeployConfig(checkpoint, out=str(out), steps=60, fault=("rejoin:1@0.5s+1s",),
                       setpoint_timeout_s=0.3, gif=False, seed=5, clock="tick")  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    _clean_exit(r)
    assert r["restarted"] == 1
    (f,) = r["faults"]
    assert (f["fault"], f["agent"], f["tick"]) == ("rejoin", 1, 10)
    assert r["disabled_by_timeout"] == [[1]]
    ((agent, tick),) = r["rejoined"][0]
    landed = 9 + round(0.3 / 0.05) + 1
    assert agent == 1 and tick == landed + round(1.0 / 0.05) == f["back_tick"]
    ticks = [x["tick"] for x in _records(out, 1)]
    assert max(ticks) == 59 and not [t for t in ticks if 10 < t < tick]  # the new process
    assert _sim(out)[-1]["active"] == 4


def test_a_spare_not_used_exits_with_the_run(checkpoint, tmp_path):
    """A rejoin fault after the episode's end: its spare process never starts the agent, and
    the run still ends with every process gone (exit 0)."""
    out = tmp_path / "spare"
    cfg = DeployConfig(checkpoint, out=str(out), steps=20, fault=("rejoin:1@30s",), gif=False, seed=7, clock="tick")  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    _clean_exit(r)
    assert r["restarted"] == 0 and r["faults"] == [] and r["disabled_by_timeout"] == [[]]
    assert (out / "agents" / "agent_1.stderr").read_text() == ""


def test_a_restart_whose_spare_died_starts_a_new_interpreter(tmp_path):
    """A spare that exited before its restart (here: its spec file is missing, so it fails at
    once) is not used and not counted as a restart: the restart spawns a new process."""
    import subprocess
    import time

    from lgtc.deploy.supervisor import AgentProcesses

    procs = AgentProcesses(tmp_path / "missing.json", 1, tmp_path / "agents", spares={0: 1})
    # a process that keeps the group alive once the agent's processes are gone (a restart joins
    # the group, as in a run where the other agents keep it)
    keeper = subprocess.Popen(["sleep", "60"], preexec_fn=lambda: os.setpgid(0, procs.pgid))
    try:
        (spare,) = procs.spares[0]
        end = time.monotonic() + 60
        while spare.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert spare.returncode not in (None, 0)  # it died waiting
        first = procs.procs[0]
        procs.restart(0)
        assert procs.procs[0] is not spare and procs.procs[0] is not first
        assert procs.retired == [first] and procs.spares[0] == []
    finally:
        procs.close(0.0)
        keeper.kill()
        keeper.wait()
    assert not group_alive(procs.pgid)


def test_bursty_loss(checkpoint, tmp_path):
    """loss:0.3,burst=4: about 30 % of the messages lost, in runs (a burst longer than
    max_stale_ticks drops the sender from S for the rest of it)."""
    out = tmp_path / "burst"
    cfg = DeployConfig(checkpoint, out=str(out), steps=60, fault=("loss:0.3,burst=4",),
                       max_stale_ticks=2, gif=False, seed=6, clock="tick", tick_exchange_ms=50.0)  # fmt: skip
    r = run_deploy(cfg)["runtime"]
    _clean_exit(r)
    recs = [x for i in range(4) for x in _records(out, i)]
    lost = sum(x["lost"] for x in recs)
    # of the messages received, about 0.3 (the chain's rate; its bursts make the fraction's
    # spread about 0.04 over these ~700 draws, so the bounds are 4 of them away)
    received = sum(x["received"] for x in recs)
    assert lost == r["messages_lost"] and received > 400 and 0.15 < lost / received < 0.45
    ages = [a for x in recs for a in x["ages"]]
    assert max(ages) <= 2 and any(a > 0 for a in ages)
    assert any(x["nbrs"] < 3 for x in recs)  # bursts longer than 2 ticks drop the sender


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="message_loss"):
        DeployConfig("x", message_loss=1.0)
    with pytest.raises(ValueError, match="dynamics"):
        DeployConfig("x", dynamics="boat")
    for bad in ("three", "kill:1", "kill:a@2s", "stall:1@2s", "stall:1@2s+0s", "loss:1.0",
                "loss:0.5,burst=0.5", "jam:1@2s", "rejoin:1@2s+", "rejoin:1@2s+s"):  # fmt: skip
        with pytest.raises(ValueError, match=r"fault=.*accepted values are kill:A@Ts"):
            DeployConfig("x", fault=(bad,))
    with pytest.raises(ValueError, match="episodes"):
        DeployConfig("x", fault=("kill:1@2s",), episodes=2)
    with pytest.raises(ValueError, match="message_loss"):
        DeployConfig("x", fault=("loss:0.2",), message_loss=0.1)
    with pytest.raises(ValueError, match="at most one loss"):
        DeployConfig("x", fault=("loss:0.2", "loss:0.1"))
    assert parse_fault("kill:3@50s") == Kill(3, 50.0) and parse_fault("rejoin:0@1.5") == Rejoin(0, 1.5)  # fmt: skip
    assert parse_fault("stall:1@8s+0.3s") == Stall(1, 8.0, 0.3)
    assert parse_fault("rejoin:3@12s+2s") == Rejoin(3, 12.0, 2.0)
    assert Rejoin(3, 12.0, 2.0).actions() == [(12.0, "kill"), (14.0, "start")]
    assert Rejoin(3, 12.0).actions() == [(12.0, "restart")]
    assert parse_fault("loss:0.3,burst=5") == Loss(0.3, 5.0) and parse_fault("loss:0.3") == Loss(
        0.3
    )
    cfg = DeployConfig("x", fault=("kill:2@5s", "kill:7@5s", "stall:1@8s+0.3s", "loss:0.3,burst=5", "rejoin:3@12s"))  # fmt: skip
    assert [type(f).__name__ for f in cfg.process_faults] == ["Kill", "Kill", "Stall", "Rejoin"]
    assert cfg.loss == (0.3, 5.0)


def test_cli_parses_faults_as_a_list():
    """``deploy sim`` takes the DeployConfig itself (no field repeated); --fault repeats."""
    import inspect

    from lgtc.deploy.commands import deploy_sim_command

    (param,) = inspect.signature(deploy_sim_command).parameters.values()
    assert "DeployConfig" in str(param.annotation)
    seen = {}

    def capture(cfg: Annotated[DeployConfig, tyro.conf.arg(name="")]) -> None:
        seen["cfg"] = cfg

    args = ["runs/a", "--fault", "kill:2@5s", "--fault", "kill:7@5s", "--fault", "loss:0.3,burst=5", "--steps", "9"]  # fmt: skip
    tyro.cli(capture, args=args)
    assert seen["cfg"] == DeployConfig("runs/a", steps=9, fault=("kill:2@5s", "kill:7@5s", "loss:0.3,burst=5"))  # fmt: skip


def test_quadrotor_dynamics_in_the_runtime(checkpoint, tmp_path):
    """The simulator flies MuJoCo quadrotors: the environment follows the bodies, whose
    speed lags the set-points (at the first tick a body has barely moved)."""
    out = tmp_path / "quad"
    res = run_deploy(DeployConfig(checkpoint, out=str(out), steps=20, dynamics="quadrotor",
                                  gif=False, seed=5, clock="tick"))  # fmt: skip
    r = res["runtime"]
    assert r["exit_codes"] == [0, 0, 0, 0] and not r["processes_left"]
    sim = [json.loads(x) for x in (out / "sim.jsonl").read_text().splitlines()]
    pos = np.array([s["pos"] for s in sim])
    cmd: dict = {}
    for i in range(4):
        for x in _records(out, i):
            cmd[(x["tick"], i)] = x
    u0 = np.array([cmd[(0, i)]["u"] for i in range(4)])
    assert np.linalg.norm(u0, axis=-1).max() > 1e-3
    # sim.jsonl's positions are after each tick's step; the start is the seed's scene
    from lgtc.env import ResourceEnv

    p0 = ResourceEnv(_env_cfg(res), 1, seed=5).pos[0].numpy()
    first = np.linalg.norm(pos[0] - p0, axis=-1)
    assert (first < 0.5 * 0.05 * np.linalg.norm(u0, axis=-1) + 1e-6).all()  # lag: < half
    assert np.abs(pos[-1] - p0).max() > 1e-3  # they fly
