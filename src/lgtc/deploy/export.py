"""A policy as ONNX: one agent's tick (two graphs, the message exchange explicit), the team
tick, a manifest, and the parity check of ``lgtc export --check`` (docs/deploy.md).

Files written by ``export_policy`` into ``DIR``:

- ``agent_message.onnx``: ``(pos [n], supply [K], kind_mode [K] int64[, state [F]]) ->
  message [D]``, the message the agent sends this tick (``lgtc.deploy.graphs.AgentMessage``);
- ``agent_step.onnx``: ``(pos, supply, consumer_pos [M, n], consumer_demand [M, K],
  consumer_radius [M], kind_mode, nbr_msg [J, D], nbr_weight [J][, state]) -> (action [n][,
  new_state [F]])``, with ``J`` (neighbours, ``>= 0``) and ``M`` dynamic (``AgentStep``);
- ``team_tick.onnx``: the batched tick, ``[B, N, ...]`` inputs with ``B``, ``N``, ``M``
  dynamic (``TeamTick``);
- ``manifest.json``: the graphs' inputs and outputs, the message layout, ``dt``, ``v_max``,
  ``C``, ``U``, the run's config and the protocol in words.

The two-call protocol per tick and agent (``U`` rounds, ``U = ModelConfig.unfolds``):
``m_i = message(own obs, x_i)``; send ``m_i``; receive the neighbours' messages of this tick
and round; ``(u_i, x_i) = step(own obs, consumers, received messages, their weights S_ij,
x_i)``. The action of the last round is the agent's command. ``assembled_tick`` runs the
protocol over a whole team; it equals the team tick up to float rounding.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from lgtc.checkpoint import atomic_write_text
from lgtc.configio import to_dict
from lgtc.deploy.graphs import AgentMessage, AgentStep, TeamTick, broadcast_inputs, message_dim
from lgtc.deploy.onnx_agent import (
    FORMAT,
    MANIFEST,
    MESSAGE,
    STEP,
    TEAM,
    OnnxAgent,
    load_manifest,
    ort_session,
)
from lgtc.env import EnvConfig, Obs
from lgtc.models import LGTCNet
from lgtc.models.graph import mask_support
from lgtc.validation import is_int, require

OPSET = 18

PROTOCOL = (
    "Per tick and agent i, U rounds (U = unfolds; the state x_i starts at 0 with the episode): "
    "m_i = agent_message(pos_i, supply_i, kind_mode, x_i); send m_i to the agents within C; "
    "receive the messages m_j of this tick and round from the neighbours j (|p_j - p_i| <= C, "
    "both active), nbr_weight_j = 1 / (number of neighbours) (the row of S = D^-1 A); "
    "(action_i, x_i) = agent_step(pos_i, supply_i, consumer_pos, consumer_demand, "
    "consumer_radius, kind_mode, nbr_msg, nbr_weight, x_i, the consumers' broadcasts of "
    "manifest['broadcasts'] if any: their latest beacon). The action of the last round is "
    "the velocity command (|u| <= v_max). A disabled agent sends nothing and outputs 0."
)


# ----- the protocol over a team ---------------------------------------------------------------
#: ``message(pos [n], supply [K], kind_mode [K], state [F] | None) -> [D]`` (numpy).
MessageFn = Callable[..., np.ndarray]
#: ``step(pos, supply, cpos, cdem, crad, kind_mode, nbr_msg [J, D], nbr_w [J], state | None,
#: bc=None) -> (action [n], new_state [F] | None)`` (numpy; ``bc``: the consumers' broadcasts
#: ``{name: array}`` that the network reads, ``lgtc.deploy.graphs.broadcast_inputs``).
StepFn = Callable[..., tuple[np.ndarray, np.ndarray | None]]


def assembled_tick(
    message: MessageFn,
    step: StepFn,
    obs: Obs,
    state: np.ndarray,
    unfolds: int,
    env_index: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """One team tick of environment ``env_index`` of ``obs`` by the per-agent protocol: every
    active agent's message, then every active agent's step with the messages of its row of the
    (masked) support, ``unfolds`` rounds. ``state [N, F]`` (``F = 0``: no state). Returns
    ``(actions [N, n], new state [N, F])``; disabled agents get zeros."""
    o = obs.index(env_index).map(lambda v: v[0])
    f32 = {"dtype": np.float32}
    pos, sup = o.agent_pos.numpy().astype(**f32), o.agent_supply.numpy().astype(**f32)
    cpos, cdem = o.consumer_pos.numpy().astype(**f32), o.consumer_demand.numpy().astype(**f32)
    crad, mode = o.consumer_radius.numpy().astype(**f32), o.kind_mode.numpy().astype(np.int64)
    active = o.active.numpy().astype(bool)
    bc = obs_broadcasts(o)
    S = mask_support(o.S.unsqueeze(0), o.active.unsqueeze(0))[0].numpy().astype(**f32)
    N, n = pos.shape
    F = state.shape[-1]
    x = state.astype(np.float32).copy()
    act = np.zeros((N, n), dtype=np.float32)
    for _ in range(unfolds):
        msgs = {i: message(pos[i], sup[i], mode, x[i] if F else None) for i in range(N) if active[i]}  # fmt: skip
        x_new = np.zeros_like(x)
        for i in msgs:
            nb = [j for j in range(N) if S[i, j] > 0]
            D = len(msgs[i])
            nm = np.stack([msgs[j] for j in nb]) if nb else np.zeros((0, D), np.float32)
            a, xn = step(pos[i], sup[i], cpos, cdem, crad, mode, nm, S[i, nb], x[i] if F else None, bc=bc)  # fmt: skip
            act[i] = a
            if F:
                x_new[i] = xn
        x = x_new
    return act, x


#: The optional ``Obs`` fields that the step and team graphs may take (the consumers'
#: broadcasts; ``lgtc.deploy.graphs.BROADCASTS``).
BROADCAST_FIELDS = ("consumer_demand0", "consumer_supply", "consumer_present")


def obs_broadcasts(o: Obs) -> dict[str, np.ndarray]:
    """The consumers' broadcasts an observation carries, ``{name: float32 array}`` (shapes as
    in ``o``: ``[M, K]``, ``[M]`` of one environment, ``[B, ...]`` of a batch)."""
    out = {}
    for f in BROADCAST_FIELDS:
        v = getattr(o, f)
        if v is not None:
            out[f] = v.numpy().astype(np.float32)
    return out


# ----- torch and onnxruntime back ends of the protocol -----------------------------------------
def torch_agent_fns(net: LGTCNet, squash: bool = False) -> tuple[MessageFn, StepFn]:
    """The protocol's two calls evaluated by the torch modules (no ONNX)."""
    msg_mod, step_mod = AgentMessage(net).eval(), AgentStep(net, squash).eval()
    names = broadcast_inputs(net)

    def t(a):
        return None if a is None else torch.from_numpy(np.asarray(a))

    @torch.no_grad()
    def message(pos, sup, mode, x):
        args = [t(pos), t(sup), t(mode)] + ([] if x is None else [t(x)])
        return msg_mod(*args).numpy()

    @torch.no_grad()
    def step(pos, sup, cpos, cdem, crad, mode, nm, nw, x, bc=None):
        args = [t(v) for v in (pos, sup, cpos, cdem, crad, mode, nm, nw)]
        extra = [t(np.asarray(bc[k], np.float32)) for k in names]
        out = step_mod(*args, *([] if x is None else [t(x)]), *extra)
        if isinstance(out, tuple):
            return out[0].numpy(), out[1].numpy()
        return out.numpy(), None

    return message, step


class OnnxTeam:
    """The team-tick graph in onnxruntime: ``tick(obs, state) -> (actions, new state)``."""

    def __init__(self, export_dir: str | os.PathLike, threads: int = 1) -> None:
        d = Path(export_dir)
        self.manifest = load_manifest(d)
        self.has_state = self.manifest["state_dim"] > 0
        self._sess = ort_session(d / TEAM, threads)
        self._in = {i.name for i in self._sess.get_inputs()}

    def feed(self, obs: Obs, state: np.ndarray | None) -> dict[str, np.ndarray]:
        feed = {
            "agent_pos": _f32(obs.agent_pos), "agent_supply": _f32(obs.agent_supply),
            "consumer_pos": _f32(obs.consumer_pos), "consumer_demand": _f32(obs.consumer_demand),
            "consumer_radius": _f32(obs.consumer_radius),
            "kind_mode": obs.kind_mode.numpy().astype(np.int64), "S": _f32(obs.S),
            "active": obs.active.numpy().astype(bool),
        }  # fmt: skip
        if self.has_state:
            feed["state"] = _f32(state)
        feed.update(obs_broadcasts(obs))
        return {k: v for k, v in feed.items() if k in self._in}

    def run(self, feed: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
        out = self._sess.run(None, feed)
        return (out[0], out[1]) if self.has_state else (out[0], None)

    def tick(self, obs: Obs, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        return self.run(self.feed(obs, state))


def _f32(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    return np.ascontiguousarray(a, dtype=np.float32)


# ----- export -----------------------------------------------------------------------------------
_ONNX_TYPES = {1: "float32", 7: "int64", 9: "bool"}


def graph_io(path: str | os.PathLike) -> dict[str, list[dict]]:
    """The inputs and outputs an ONNX file declares: name, shape (ints, or the names of the
    dynamic axes) and dtype. An input the graph does not use is left out by the exporter
    (e.g. ``kind_mode`` of the relative encoder's message graph)."""
    import onnx

    g = onnx.load(str(path), load_external_data=False).graph

    def row(v) -> dict:
        t = v.type.tensor_type
        dims = [d.dim_param if d.dim_param else d.dim_value for d in t.shape.dim]
        return {
            "name": v.name,
            "shape": dims,
            "dtype": _ONNX_TYPES.get(t.elem_type, str(t.elem_type)),
        }

    inits = {i.name for i in g.initializer}
    return {
        "inputs": [row(v) for v in g.input if v.name not in inits],
        "outputs": [row(v) for v in g.output],
    }


def _example(net: LGTCNet, env_cfg: EnvConfig, squash: bool):
    """Example inputs of the three graphs (a reset of the task, a few neighbours)."""
    from lgtc.env import ResourceEnv

    env = ResourceEnv(env_cfg, batch_size=1, seed=0)
    obs = env.observe()
    o = obs.map(lambda v: v[0])
    F, D = net.cfg.state_features, message_dim(net)
    x1 = torch.zeros(F)
    J = 2
    msg_args = (o.agent_pos[0], o.agent_supply[0], obs.kind_mode)
    step_args = (
        o.agent_pos[0], o.agent_supply[0], o.consumer_pos, o.consumer_demand, o.consumer_radius,
        obs.kind_mode, torch.zeros(J, D), torch.full((J,), 0.5),
    )  # fmt: skip
    team_args = (obs.agent_pos, obs.agent_supply, obs.consumer_pos, obs.consumer_demand,
                 obs.consumer_radius, obs.kind_mode, obs.S, obs.active)  # fmt: skip
    if F:
        msg_args += (x1,)
        step_args += (x1,)
        team_args += (torch.zeros(1, env_cfg.n_agents, F),)
    for name in broadcast_inputs(net):
        v = getattr(obs, name)
        if v is None:
            raise ValueError(
                f"the network reads {name} but the task does not observe it: set "
                "EnvConfig.observe_coverage / observe_presence as the network was trained"
            )
        step_args += (v[0],)
        team_args += (v,)
    return msg_args, step_args, team_args


def _export(module, args, path: Path, inputs, outputs, dynamic_axes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        torch.onnx.export(
            module, args, str(tmp), input_names=inputs, output_names=outputs,
            dynamic_axes=dynamic_axes, opset_version=OPSET, dynamo=False,
            do_constant_folding=True,
        )  # fmt: skip
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@dataclass(frozen=True)
class ExportResult:
    """What ``export_policy`` wrote."""

    out_dir: Path
    manifest: dict


#: ``ModelConfig`` switches whose inputs the deploy protocol does not carry (the neighbours'
#: supplies, a second message round). The consumers' coverage and presence broadcasts are
#: carried (the consumer beacon, docs/deploy.md §2).
_OFF_PROTOCOL = ("rank_features", "claim_features")


def _check_exportable(net: LGTCNet, env_cfg: EnvConfig) -> None:
    """``export_policy``'s refusals: a head, task or network that the graphs cannot serve."""
    if net.head != "policy":
        raise ValueError(f"export needs a 'policy' network, got head={net.head!r}")
    if env_cfg.n_kinds != net.cfg.n_kinds or env_cfg.dim != net.cfg.dim:
        raise ValueError(
            f"env_cfg has K={env_cfg.n_kinds}, n={env_cfg.dim}; the network was built for "
            f"n_kinds={net.cfg.n_kinds}, dim={net.cfg.dim}"
        )
    extra = [f for f in _OFF_PROTOCOL if getattr(net.cfg, f)]
    if extra:
        raise ValueError(
            f"the network reads what the deploy protocol does not carry ({', '.join(extra)}): "
            "its step takes the agent's position, supply and state, the consumers' position, "
            "outstanding demand, radius and beacon (coverage, presence), and one message round "
            "of the neighbours' positions (and states); export a network with these switches "
            "False"
        )
    if env_cfg.comm_max_neighbors is not None:
        raise ValueError(
            f"env_cfg.comm_max_neighbors={env_cfg.comm_max_neighbors}: the deploy protocol "
            "gives an agent every neighbour it hears within comm_radius (docs/deploy.md §2), "
            "not its k nearest; export a checkpoint trained with comm_max_neighbors=None"
        )
    k = net.cfg.consumer_topk
    if k is not None and env_cfg.n_consumers < k:
        raise ValueError(
            f"the network has consumer_topk={k}: export it with n_consumers >= {k}, got "
            f"{env_cfg.n_consumers} (the graphs' top-k is traced with k = min(k, M), so they "
            f"would keep {env_cfg.n_consumers} consumers of any M; they run for M >= k)"
        )


def export_policy(
    net: LGTCNet,
    env_cfg: EnvConfig,
    out_dir: str | os.PathLike,
    squash: bool = False,
    config: dict | None = None,
    source: str | None = None,
) -> ExportResult:
    """Write the three ONNX graphs and ``manifest.json`` of policy ``net`` into ``out_dir``.

    Args:
        net: a 'policy' ``LGTCNet`` (any variant and encoder).
        env_cfg: the task (dt, v_max, C, N, M, K and the kind modes go into the manifest; the
            graphs work for any N, M; with ``ModelConfig.consumer_topk = k``, M >= k, and
            ``env_cfg`` must have M >= k).
        squash: the SAC actors' ``v_max tanh`` squash (``AlgoSpec.squash``).
        config: the run's config as a dict (stored in the manifest), or None.
        source: the checkpoint exported (stored in the manifest), or None.
    """
    import warnings

    _check_exportable(net, env_cfg)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    c = net.cfg
    n, K, G, F, D = c.dim, c.n_kinds, c.feat_dim, c.state_features, message_dim(net)
    st = ["state"] if F else []
    bcs = list(broadcast_inputs(net))
    msg_in = ["pos", "supply", "kind_mode", *st]
    step_in = ["pos", "supply", "consumer_pos", "consumer_demand", "consumer_radius",
               "kind_mode", "nbr_msg", "nbr_weight", *st, *bcs]  # fmt: skip
    team_in = ["agent_pos", "agent_supply", "consumer_pos", "consumer_demand",
               "consumer_radius", "kind_mode", "S", "active", *st, *bcs]  # fmt: skip
    step_out = ["action", *(["new_state"] if F else [])]
    dyn_step = {"consumer_pos": {0: "M"}, "consumer_demand": {0: "M"},
                "consumer_radius": {0: "M"}, "nbr_msg": {0: "J"}, "nbr_weight": {0: "J"}}  # fmt: skip
    dyn_team = {"agent_pos": {0: "B", 1: "N"}, "agent_supply": {0: "B", 1: "N"},
                "consumer_pos": {0: "B", 1: "M"}, "consumer_demand": {0: "B", 1: "M"},
                "consumer_radius": {0: "B", 1: "M"}, "S": {0: "B", 1: "N", 2: "N"},
                "active": {0: "B", 1: "N"}, "action": {0: "B", 1: "N"}}  # fmt: skip
    if F:
        dyn_team.update(state={0: "B", 1: "N"}, new_state={0: "B", 1: "N"})
    for b in bcs:
        dyn_step[b] = {0: "M"}
        dyn_team[b] = {0: "B", 1: "M"}
    msg_args, step_args, team_args = _example(net, env_cfg, squash)
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad(), net.frozen(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _export(AgentMessage(net), msg_args, out / MESSAGE, msg_in, ["message"], {})
            _export(AgentStep(net, squash), step_args, out / STEP, step_in, step_out, dyn_step)
            _export(TeamTick(net, squash), team_args, out / TEAM, team_in, step_out, dyn_team)
    finally:
        net.train(was_training)
    manifest = {
        "format": FORMAT,
        "protocol": PROTOCOL,
        "graphs": {
            "message": {"file": MESSAGE, **graph_io(out / MESSAGE)},
            "step": {"file": STEP, **graph_io(out / STEP)},
            "team": {"file": TEAM, **graph_io(out / TEAM)},
        },
        "message_dim": D,
        "message_layout": {"pos": [0, n], "psi": [n, n + G], "state": [n + G, D]},
        "state_dim": F,
        "broadcasts": bcs,
        "unfolds": c.unfolds if c.has_state else 1,
        "variant": c.variant,
        "encoder": c.encoder,
        "squash": bool(squash),
        "dim": n,
        "n_kinds": K,
        "kind_modes": list(env_cfg.kind_modes),
        "dt": env_cfg.dt,
        "v_max": c.v_max,
        "env_v_max": env_cfg.v_max,
        "comm_radius": env_cfg.comm_radius,
        "n_agents": env_cfg.n_agents,
        "n_consumers": env_cfg.n_consumers,
        "model": to_dict(c),
        "env": to_dict(env_cfg),
        "config": config,
        "source": source,
        "opset": OPSET,
    }
    atomic_write_text(out / MANIFEST, json.dumps(manifest, indent=1))
    return ExportResult(out, manifest)


def manifest_env(manifest: dict) -> EnvConfig:
    """The task ``EnvConfig`` stored in a manifest."""
    from lgtc.configio import from_dict

    return from_dict(EnvConfig, manifest["env"])


def export_checkpoint(checkpoint: str | os.PathLike, out_dir: str | os.PathLike) -> ExportResult:
    """``export_policy`` of a checkpoint's policy (no code is executed to load it)."""
    from lgtc.eval.policy import load_networks

    nets = load_networks(checkpoint)
    return export_policy(
        nets.policy, nets.cfg.env, out_dir, squash=nets.cfg.spec.squash,
        config=to_dict(nets.cfg), source=nets.path,
    )  # fmt: skip


# ----- parity ------------------------------------------------------------------------------------
def record_episodes(
    net: LGTCNet, env_cfg: EnvConfig, episodes: int, seed: int, squash: bool = False,
    steps: int | None = None,
) -> tuple[list[Obs], list[torch.Tensor]]:  # fmt: skip
    """Run the torch team policy on ``episodes`` seeded episodes at once (one batch, seed
    ``seed``) and record, per step, the observation ``[B, ...]`` and the action ``[B, N, n]``."""
    from lgtc.eval.policy import NetPolicy
    from lgtc.eval.rollout import run_episodes

    obs_seq, act_seq = [], []

    def on_step(s) -> None:
        obs_seq.append(s.obs)
        act_seq.append(s.action.clone())

    pol = NetPolicy(net, squash=squash)
    run_episodes(env_cfg, pol, episodes, seed, episodes, steps=steps, on_step=on_step)
    return obs_seq, act_seq


def parity(
    export_dir: str | os.PathLike,
    net: LGTCNet,
    env_cfg: EnvConfig,
    episodes: int = 10,
    seed: int = 0,
    steps: int | None = None,
    squash: bool = False,
) -> dict:
    """Recorded episodes of the torch team tick replayed through the exported graphs.

    The torch policy runs ``episodes`` episodes in the batched env; every recorded
    observation is fed to (a) the per-agent graphs assembled over the team
    (``assembled_tick``, onnxruntime) and (b) the team-tick graph, each carrying its own
    state. Returns the largest absolute action differences against the torch actions
    (``max_abs_diff_agent``, ``max_abs_diff_team``) and the number of agent-ticks compared.
    """
    require(is_int(episodes) and episodes >= 1, "episodes", "an integer >= 1", episodes)
    obs_seq, act_seq = record_episodes(net, env_cfg, episodes, seed, squash, steps)
    agent, team = OnnxAgent(export_dir), OnnxTeam(export_dir)
    U = agent.manifest["unfolds"]
    B, N = obs_seq[0].active.shape
    F = agent.manifest["state_dim"]
    xa = np.zeros((B, N, F), np.float32)
    xt = np.zeros((B, N, F), np.float32)
    da = dt_ = 0.0
    count = 0
    for obs, ref in zip(obs_seq, act_seq):
        ref_np = ref.numpy()
        a_team, xt_new = team.tick(obs, xt)
        if F:
            xt = xt_new
        dt_ = max(dt_, float(np.abs(a_team - ref_np).max()))
        for b in range(B):
            a, xa[b] = assembled_tick(agent.message, agent.step, obs, xa[b], U, b)
            da = max(da, float(np.abs(a - ref_np[b]).max()))
        count += int(obs.active.sum())
    return {
        "max_abs_diff_agent": da,
        "max_abs_diff_team": dt_,
        "episodes": episodes,
        "steps": len(obs_seq),
        "agent_ticks": count,
        "finite": bool(math.isfinite(da) and math.isfinite(dt_)),
    }
