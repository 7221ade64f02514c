"""The ``lgtc export`` and ``lgtc deploy sim`` commands (docs/deploy.md)."""

from __future__ import annotations

import json
from pathlib import Path

from tyro.conf import Positional

from lgtc.checkpoint import atomic_write_text


def export_command(
    checkpoint: Positional[str],
    out: str = "export",
    check: bool = False,
    episodes: int = 10,
    seed: int = 0,
    steps: int | None = None,
    tolerance: float = 1e-5,
) -> dict:
    """Export a checkpoint's policy as ONNX: one agent's tick as two graphs (the message it
    sends; its step from the messages it received), the team tick, and ``manifest.json``.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        out: output directory.
        check: replay ``episodes`` recorded episodes of the torch team tick through the
            per-agent graphs (assembled over the team) and the team graph, report the largest
            action differences (written to ``OUT/parity.json``), and fail above ``tolerance``.
        episodes: episodes of the parity check.
        seed: seed of the parity episodes.
        steps: steps per parity episode (default: the task's episode length).
        tolerance: largest accepted action difference of the check.
    """
    from lgtc.configio import to_dict
    from lgtc.deploy.export import export_policy, parity
    from lgtc.eval.policy import load_networks

    nets = load_networks(checkpoint)
    squash = nets.cfg.spec.squash
    res = export_policy(
        nets.policy, nets.cfg.env, out, squash=squash, config=to_dict(nets.cfg), source=nets.path
    )
    m = res.manifest
    print(
        f"wrote {out}: agent_message.onnx, agent_step.onnx, team_tick.onnx, manifest.json "
        f"(message {m['message_dim']} floats, state {m['state_dim']}, {m['unfolds']} round(s) "
        "per tick)"
    )
    report: dict = {"out": str(out), "manifest": str(Path(out) / "manifest.json")}
    if check:
        p = parity(out, nets.policy, nets.cfg.env, episodes, seed, steps, squash)
        atomic_write_text(Path(out) / "parity.json", json.dumps(p, indent=1))
        print(
            f"parity over {p['episodes']} episodes ({p['agent_ticks']} agent-ticks): largest "
            f"action difference per-agent {p['max_abs_diff_agent']:.3g}, team "
            f"{p['max_abs_diff_team']:.3g} (tolerance {tolerance:g})"
        )
        report["parity"] = p
        worst = max(p["max_abs_diff_agent"], p["max_abs_diff_team"])
        if not (worst <= tolerance):
            raise SystemExit(f"lgtc export: parity check failed: {worst:.3g} > {tolerance:g}")
    return report


def deploy_sim_command(
    checkpoint: Positional[str],
    out: str = "deploy",
    episodes: int = 1,
    seed: int = 0,
    steps: int | None = None,
    n_agents: int | None = None,
    n_consumers: int | None = None,
    scenario: str = "task",
    dynamics: str = "integrator",
    message_loss: float = 0.0,
    latency_ms: float = 0.0,
    kill_agent: str | None = None,
    cbf: bool = True,
    exchange_ms: float = 20.0,
    max_stale_ticks: int = 2,
    setpoint_timeout_s: float = 0.5,
    gif: bool = True,
    export_dir: str | None = None,
) -> dict:
    """A decentralized run on one machine: one simulator process (B = 1, 20 Hz wall-clock)
    and one OS process per agent running the exported policy (onnxruntime) and the local CBF
    filter, talking to neighbours within C over Eclipse Zenoh on loopback
    (``lgtc.deploy.runtime``; docs/deploy.md). Writes OUT/results.json, OUT/episode.gif and the
    per-tick logs.

    Args:
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory.
        out: output directory.
        episodes: episodes back to back (episode k uses seed + k, as lgtc eval --batch-size 1).
        seed: seed of the first episode.
        steps: ticks per episode (default: the task's episode length).
        n_agents: N (default: the training task's; 5 for --scenario discharge).
        n_consumers: M (default: the training task's; 3 for --scenario discharge).
        scenario: 'task' (the training task) or 'discharge' (the paper's hardware scenario).
        dynamics: 'integrator' or 'quadrotor' (MuJoCo Crazyflie-size quadrotors).
        message_loss: probability that an agent-to-agent message is lost.
        latency_ms: one-way latency added to every agent-to-agent message.
        kill_agent: 'A@Ts': SIGKILL agent A's process T seconds into the episode.
        cbf: filter commands with the local CBF.
        exchange_ms: deadline of the neighbour exchange within the 50 ms tick.
        max_stale_ticks: a lost message is replaced by the sender's last one up to this age.
        setpoint_timeout_s: an agent silent this long is treated as landed (disabled).
        gif: write OUT/episode.gif of the first episode.
        export_dir: run an existing export instead of exporting the checkpoint.
    """
    from lgtc.deploy.runtime import DeployConfig, run_deploy

    cfg = DeployConfig(
        checkpoint=checkpoint, out=out, export_dir=export_dir, episodes=episodes, seed=seed,
        steps=steps, n_agents=n_agents, n_consumers=n_consumers, scenario=scenario,
        dynamics=dynamics, message_loss=message_loss, latency_ms=latency_ms,
        kill_agent=kill_agent, cbf=cbf, exchange_ms=exchange_ms,
        max_stale_ticks=max_stale_ticks, setpoint_timeout_s=setpoint_timeout_s, gif=gif,
    )  # fmt: skip
    res = run_deploy(cfg)
    m, r = res["deploy-sim"], res["runtime"]
    print(
        f"deploy sim: {m['episodes']} episode(s), demand satisfied {m['demand_satisfied']:.3f}, "
        f"collisions {m['collisions']:.2f}, min distance {r['min_pairwise_distance']:.3f}; "
        f"deadline misses {r['deadline_misses']} ({r['miss_ticks']} ticks of {r['ticks']}), "
        f"stale messages {100 * r['stale_fraction']:.1f} %, set-point p99 "
        f"{r['setpoint_ms_p99']} ms; processes left: {r['processes_left']}"
    )
    if "kill" in r:
        print(f"killed: {r['kill']}")
    print(f"wrote {out}/results.json" + (", episode.gif" if gif else ""))
    return res
