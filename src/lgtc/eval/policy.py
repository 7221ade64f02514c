"""Trained networks from a checkpoint, and a policy network as a ``Policy`` callable
``(env, obs) -> actions`` for rollouts and rendering."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import torch

from lgtc.algos.config import TrainConfig, load_train_config
from lgtc.checkpoint import CheckpointError, load_checkpoint, resolve_checkpoint, unprefixed
from lgtc.env import Obs, ResourceEnv
from lgtc.models import Aux, LGTCNet, ModelConfig


def step_state(net: LGTCNet, x: torch.Tensor | None, env: ResourceEnv, obs: Obs) -> tuple:
    """One tick of ``net`` carrying its recurrent team state per environment: ``x`` is made at
    ``x(0)`` when missing or of another ``[B, N]``, and reset where ``env.steps == 0`` (a fresh
    episode). Returns ``net(obs, x)``: ``(output, next state [B, N, F], aux)``."""
    B, N = obs.active.shape
    if x is None or tuple(x.shape[:2]) != (B, N):
        x = net.initial_state(B, N, dtype=obs.agent_pos.dtype)
    fresh = env.steps == 0
    if fresh.any():
        x = LGTCNet.reset_state(x, fresh)
    return net(obs, x)


class NetPolicy:
    """Runs a policy ``LGTCNet`` at the environment rate with its recurrent team state.

    The state of environment ``b`` is reset to ``x(0)`` whenever ``env.steps[b] == 0`` (a
    fresh episode), so one object serves consecutive episodes. ``deterministic`` uses the
    Gaussian mean; otherwise samples with ``generator``. ``squash``: the method's actions are
    tanh-squashed (``PolicyOutput.action``). Works for any N, M (same weights).
    """

    def __init__(
        self,
        net: LGTCNet,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
        squash: bool = False,
    ) -> None:
        if net.head != "policy":
            raise ValueError(f"NetPolicy needs a 'policy' network, got head={net.head!r}")
        self.net, self.deterministic, self.gen, self.squash = (
            net.eval(),
            deterministic,
            generator,
            squash,
        )
        self.x: torch.Tensor | None = None
        self.aux: Aux | None = None

    @torch.no_grad()
    def __call__(self, env: ResourceEnv, obs: Obs) -> torch.Tensor:
        out, self.x, self.aux = step_state(self.net, self.x, env, obs)
        noise = None
        if not self.deterministic:
            noise = torch.randn(out.mean.shape, generator=self.gen, dtype=out.mean.dtype)
            noise = noise.to(out.mean.device)  # drawn on the CPU generator: same on any device
        return out.action(self.net.cfg.v_max, self.squash, noise)

    @staticmethod
    def of(net: LGTCNet, cfg: TrainConfig) -> NetPolicy:
        """The deterministic policy of a run's policy network (squashed for SAC runs)."""
        return NetPolicy(net, squash=cfg.spec.squash)


@dataclass(frozen=True)
class Networks:
    """The networks of a checkpoint and its run config."""

    policy: LGTCNet
    value: LGTCNet | None
    """The value network (the method's ``value_head``: 'value', or 'vector_value' for
    MOMAPPO); None if the checkpoint stores none (the SAC methods store critics)."""
    cfg: TrainConfig
    path: str
    """The resolved checkpoint directory."""

    @property
    def label(self) -> str:
        """Method name for tables and legends (the run's algorithm, e.g. 'lgtc-ippo')."""
        return self.cfg.algo

    @property
    def has_state(self) -> bool:
        """Whether the networks carry a recurrent LGTC state (False for 'ippo' / 'momappo')."""
        return self.cfg.model_config.state_features > 0

    def net_policy(self) -> NetPolicy:
        """The deterministic policy (squashed for SAC runs)."""
        return NetPolicy.of(self.policy, self.cfg)


def load_networks(checkpoint: str | Path) -> Networks:
    """Policy and value networks of a checkpoint (a run directory or a checkpoint directory),
    built from the run's config; no code is executed (safetensors + JSON). Tensors that do not
    fit the config raise ``CheckpointError`` naming the field and both values."""
    tensors, meta = load_checkpoint(checkpoint)
    path = resolve_checkpoint(checkpoint)
    cfg = load_train_config(meta["config"])
    policy = _load_net(cfg.model_config, "policy", unprefixed("policy", tensors), path)
    vt, value = unprefixed("value", tensors), None
    if vt and cfg.spec.value_head in ("value", "vector_value"):
        value = _load_net(cfg.model_config, cfg.spec.value_head, vt, path).eval()
    return Networks(policy.eval(), value, cfg, str(path))


#: ``ModelConfig`` fields that set tensor shapes: the candidates a mismatch is explained by.
SHAPE_FIELDS = ("feat_dim", "state_dim", "encoder_hidden", "n_kinds", "dim")


def _shapes(tensors: dict[str, torch.Tensor]) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in tensors.items()}


def _load_net(model: ModelConfig, head: str, tensors: dict, path: Path) -> LGTCNet:
    """``LGTCNet(model, head)`` with ``tensors`` loaded; ``CheckpointError`` if they do not fit."""
    net = LGTCNet(model, head)
    want, got = _shapes(net.state_dict()), _shapes(tensors)
    if want != got:
        raise CheckpointError(mismatch_message(model, head, got, want, path))
    net.load_state_dict(tensors)
    return net


def mismatch_message(model: ModelConfig, head: str, got: dict, want: dict, path: str | Path) -> str:
    """Why stored tensor shapes ``got`` differ from ``want`` (those of ``model``): the
    ``SHAPE_FIELDS`` field whose other value gives exactly ``got``, with both values, or else
    the first tensor that differs."""
    diff = sorted(k for k in got.keys() | want.keys() if got.get(k) != want.get(k))
    dims = sorted({d for k in diff for d in got.get(k, ())})
    for name in SHAPE_FIELDS:
        for v in dims:
            if v == getattr(model, name):
                continue
            try:
                alt = LGTCNet(replace(model, **{name: v}), head)
            except (ValueError, RuntimeError):
                continue
            if _shapes(alt.state_dict()) == got:
                return (
                    f"checkpoint {path} does not match its meta.json: the config says "
                    f"model.{name}={getattr(model, name)} but the {head} tensors were made with "
                    f"model.{name}={v}"
                )
    k = diff[0]
    return (
        f"checkpoint {path} does not match its meta.json: {head} tensor {k} has shape "
        f"{got.get(k, 'none')} in the checkpoint and {want.get(k, 'none')} from the config"
    )


def load_policy(path: str | Path) -> tuple[LGTCNet, TrainConfig]:
    """The policy network and the run's config from a checkpoint (no code is executed)."""
    nets = load_networks(path)
    return nets.policy, nets.cfg


def policy_from_checkpoint(path: str | Path) -> tuple[NetPolicy, TrainConfig]:
    """The deterministic ``NetPolicy`` of a checkpoint (squashed for SAC runs) and its config."""
    nets = load_networks(path)
    return nets.net_policy(), nets.cfg


def evaluator(episodes: int, seed: int, batch_size: int = 10):
    """``evaluate(trainer) -> metrics`` for ``lgtc.algos.runner.train``: the trainer's
    deterministic policy on ``episodes`` fixed-seed episodes of its task (the same every
    time), the means and standard deviations of ``run_episodes``' metrics; the environments on
    the trainer's device (``RunConfig.device``), where its policy is."""
    from lgtc.eval.rollout import run_episodes

    def evaluate(tr) -> dict[str, float]:
        pol, b = NetPolicy.of(tr.policy, tr.cfg), min(batch_size, episodes)
        r = run_episodes(tr.cfg.env, pol, episodes, seed, b, device=tr.device)
        keys = ("return_per_agent", "demand_satisfied", "collisions")
        return {k: float(r[k]) for m in keys for k in (m, f"{m}_std")}

    return evaluate
