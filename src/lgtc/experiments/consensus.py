"""``lgtc experiment consensus``: does the cluster consensus carry information?
(docs/experiments, the consensus page)

A chain of 5 agents along the arena's diagonal, 0.6 apart (the communication radius C = 1
links neighbours only, so agent k is k hops from agent 0), the consumers of a sampled scene,
nobody moving. The policy network runs ``ticks`` environment ticks on this constant
observation, carrying its LGTC state, twice: as is, and with one input of agent 0 changed
persistently from the first tick on:

- ``supply``: agent 0's supply of the kind it carries + 0.5;
- ``demand``: the outstanding demand of the consumer agent 0 selects (its gate's consumer)
  + 0.5 on each kind that consumer demands.

Reported per checkpoint, over ``scenes`` scenes: the share of scenes in which the state of the
agent ``k`` hops away changed at all by the last tick, the mean ``max |dx|`` per hop, the share
in which agent 0's selected consumer (the argmax gate) flipped at some tick, and the mean
change of agent 0's action (which the readout takes from the input directly).

    lgtc experiment consensus CKPT [CKPT ...] [--out docs/results/adapt/consensus.json]
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import torch
from tyro.conf import Positional

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.env.scenario import Scene, sample_scene
from lgtc.eval.policy import load_networks
from lgtc.experiments.common import write_json
from lgtc.threads import set_threads
from lgtc.validation import is_int

#: Agents on the chain.
CHAIN = 5


def chain_scenes(cfg: EnvConfig, scenes: int, seed: int) -> Scene:
    """``scenes`` sampled scenes with the agents moved onto the diagonal chain."""
    sc = sample_scene(cfg, scenes, torch.Generator().manual_seed(seed))
    t = (torch.arange(CHAIN, dtype=torch.float64) - (CHAIN - 1) / 2) * 0.6 / 2**0.5
    pos = torch.stack([t, t], -1).expand(scenes, -1, -1).clone()
    return replace(sc, agent_pos=pos)


def cell_numbers(net) -> dict:
    """The cell's leak against its coupling: per feature ``q``, ``tau_q`` and
    ``a_q = sum_r |Abar_qr|``; a neighbour's state enters at most with weight
    ``h a_q / (1 + h tau_q)`` per unfold (``lgtc.models.lgtc_cell``), the per-hop gain bound."""
    cell = net.cell
    if cell is None:
        return {}
    with torch.no_grad():
        abar = cell.coupling()
        tau, a = cell.leak(abar), abar.abs().sum(-1)
        gain = cell.h * a / (1 + cell.h * tau)
    return {
        "tau_mean": float(tau.mean()), "coupling_rowsum_mean": float(a.mean()),
        "hop_gain_bound_max": float(gain.max()), "hop_gain_bound_mean": float(gain.mean()),
    }  # fmt: skip


def probe(ckpt: str, kind: str, scenes: int, ticks: int, seed: int) -> dict:
    """The figures of one checkpoint and perturbation ``kind`` ('supply' or 'demand'; the
    module's docstring)."""
    nets = load_networks(ckpt)
    net = nets.policy
    cfg = replace(nets.cfg.env, n_agents=CHAIN, kinds_per_agent=1)
    env = ResourceEnv(cfg, batch_size=scenes, seed=seed)
    obs = env.set_scene(chain_scenes(cfg, scenes, seed))
    if int((obs.S[0] > 0).sum()) != 2 * (CHAIN - 1):
        raise ValueError(
            f"checkpoint={ckpt!r}: its task's communication radius links more than the chain's "
            "neighbours (0.6 apart): accepted values are tasks with a radius in [0.6, 1.2)"
        )
    with torch.no_grad():
        _, _, aux0 = net(obs, None)
        b = torch.arange(scenes)
        if kind == "supply":
            carried = obs.agent_supply[:, 0].argmax(-1)
            sup = obs.agent_supply.clone()
            sup[b, 0, carried] += 0.5
            pert = replace(obs, agent_supply=sup)
        else:
            m = aux0.selected[:, 0]
            dem = obs.consumer_demand.clone()
            wants = env.demand0[b, m] > 0
            dem[b, m] = dem[b, m] + 0.5 * wants
            pert = replace(obs, consumer_demand=dem)
        x = xp = None
        flipped = torch.zeros(scenes, dtype=torch.bool)
        for _ in range(ticks):
            out, x, aux = net(obs, x)
            outp, xp, auxp = net(pert, xp)
            flipped |= aux.selected[:, 0] != auxp.selected[:, 0]
    dx = (x - xp).abs().amax(-1)  # [scenes, CHAIN]
    da = (out.mean - outp.mean).norm(dim=-1)[:, 0]
    moved = dx[:, 0] > 0
    return {
        "state_changed_share_per_hop": (dx > 0).double().mean(0).tolist(),
        "state_change_mean_per_hop": dx.double().mean(0).tolist(),
        "state_change_mean_per_hop_where_own_changed": (
            dx[moved].double().mean(0).tolist() if moved.any() else None
        ),
        "gate_flipped_share": float(flipped.double().mean()),
        "action_change_agent0": float(da.double().mean()),
        "action_change_agent0_state_unchanged": (
            float(da[~moved].double().mean()) if (~moved).any() else None
        ),
        "has_state": nets.has_state,
        **cell_numbers(net),
        "encoder": nets.cfg.model_config.encoder,
    }


def consensus_command(
    checkpoints: Positional[tuple[str, ...]],
    scenes: int = 50,
    ticks: int = 30,
    seed: int = 0,
    out: str = "docs/results/adapt/consensus.json",
) -> dict:
    """Does the cluster consensus carry information (the module's probe: one input of agent 0
    on a 5-agent chain changed, how far the change travels)? Prints a line per checkpoint and
    perturbation; writes ``out``; returns its content.

    Args:
        checkpoints: run directories (their latest checkpoint) or checkpoint directories.
        scenes: sampled scenes per checkpoint.
        ticks: environment ticks the network runs on the constant observation.
        seed: seed of the scenes.
        out: the JSON file written.
    """
    if not checkpoints:
        raise ValueError("checkpoints is empty: accepted values are one or more checkpoints")
    for name, v in (("scenes", scenes), ("ticks", ticks)):
        if not (is_int(v) and v >= 1):
            raise ValueError(f"{name}={v!r} is invalid: accepted values are integers >= 1")
    set_threads(1)
    res: dict = {"scenes": scenes, "ticks": ticks, "seed": seed, "runs": {}}
    t0, c0 = time.perf_counter(), time.process_time()
    for ckpt in checkpoints:
        name = Path(ckpt).name
        res["runs"][name] = {k: probe(ckpt, k, scenes, ticks, seed) for k in ("supply", "demand")}
        for k, r in res["runs"][name].items():
            share = " ".join(f"{v:.2f}" for v in r["state_changed_share_per_hop"])
            size = " ".join(f"{v:.1e}" for v in r["state_change_mean_per_hop"])
            print(f"{name:<24} +0.5 {k:<6}: state changed (share per hop 0..4) {share}; "
                  f"mean max|dx| {size}; gate flipped {r['gate_flipped_share']:.2f}; "
                  f"agent 0's action moved {r['action_change_agent0']:.3f}; per-hop gain bound "
                  f"max {r.get('hop_gain_bound_max', float('nan')):.3f}")  # fmt: skip
    res["wall_s"], res["cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    write_json(out, res)
    print(f"wrote {out} ({res['wall_s']:.1f} s wall, {res['cpu_s']:.1f} s CPU)")
    return res
