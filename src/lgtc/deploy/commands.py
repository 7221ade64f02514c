"""The ``lgtc export`` and ``lgtc deploy sim`` commands (docs/deploy.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import tyro
from tyro.conf import Positional

from lgtc.checkpoint import RECOMMENDED, atomic_write_text
from lgtc.deploy.config import DeployConfig


def export_command(
    checkpoint: Positional[str] = RECOMMENDED,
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
        checkpoint: a run directory (its latest checkpoint) or a checkpoint directory;
            default: the recommended policy (docs/results/checkpoints/default).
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


def deploy_sim_command(cfg: Annotated[DeployConfig, tyro.conf.arg(name="")]) -> dict:
    """A decentralized run on one machine: one simulator process (B = 1, 20 Hz wall-clock)
    and one OS process per agent running the exported policy (onnxruntime) and the local CBF
    filter, talking to neighbours within C over Eclipse Zenoh on loopback
    (``lgtc.deploy.runtime``; docs/deploy.md). Faults with ``--fault``, repeatable
    (``--fault kill:2@5s --fault stall:1@8s+0.3s --fault loss:0.3,burst=5``). Writes
    OUT/results.json, OUT/episode.gif and the per-tick logs."""
    from lgtc.deploy.supervisor import run_deploy

    res = run_deploy(cfg)
    m, r = res["deploy-sim"], res["runtime"]
    print(
        f"deploy sim: {m['episodes']} episode(s), demand satisfied {m['demand_satisfied']:.3f}, "
        f"collisions {m['collisions']:.2f}, min distance {r['min_pairwise_distance']:.3f}; "
        f"deadline misses {r['deadline_misses']} ({r['miss_ticks']} ticks of {r['ticks']}; "
        f"{r['fault_misses']} in fault windows), stale messages "
        f"{100 * r['stale_fraction']:.1f} %, set-point p99 {r['setpoint_ms_p99']} ms; "
        f"processes left: {r['processes_left']}"
    )
    for f in r["faults"]:
        print(f"fault: {f}")
    if any(r["rejoined"]):
        print(f"rejoined (agent, tick) per episode: {r['rejoined']}")
    print(f"wrote {cfg.out}/results.json" + (", episode.gif" if cfg.gif else ""))
    return res
