"""The device path (issue 22.3) on the CPU: 'auto' resolves to CUDA only where it exists, and
the env, the network and the evaluation give the same results as on 'cpu'."""

from __future__ import annotations

import pytest
import torch

from lgtc.env import EnvConfig, ResourceEnv
from lgtc.eval.commands import eval_command
from lgtc.eval.rollout import run_episodes
from lgtc.models import LGTCNet, ModelConfig
from lgtc.validation import resolve_device

CKPT = "docs/results/checkpoints/lgtc-ippo-guided-s2"


def test_resolve_device() -> None:
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")
    with pytest.raises(ValueError, match=r"accepted values are.*auto"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")


def test_env_and_network_on_auto_match_cpu() -> None:
    cfg = EnvConfig()
    torch.manual_seed(0)
    net = LGTCNet(ModelConfig()).eval()
    out = {}
    for dev in ("cpu", "auto"):
        env = ResourceEnv(cfg, batch_size=3, seed=2, device=dev)
        assert env.pos.device.type == resolve_device(dev).type
        model = net.to(env.device)
        obs = env.observe()
        x = model.initial_state(3, cfg.n_agents, device=env.device)
        with torch.no_grad():
            for _ in range(5):
                o, x, _ = model(obs, x)
                obs, rew, *_ = env.step(o.action(cfg.v_max))
        out[dev] = (env.pos.cpu(), rew.cpu(), env.assignment.cpu())
    if resolve_device("auto").type == "cpu":  # bit-identical on the same device
        for a, b in zip(out["cpu"], out["auto"], strict=True):
            assert torch.equal(a, b)


def test_evaluation_on_auto() -> None:
    cfg = EnvConfig()
    zero = lambda env, obs: torch.zeros(env.B, cfg.n_agents, cfg.dim, device=env.device)  # noqa: E731
    a = run_episodes(cfg, zero, 2, seed=1, batch_size=2, device="auto")
    b = run_episodes(cfg, zero, 2, seed=1, batch_size=2, device="cpu")
    assert a["per_episode"] == b["per_episode"] or resolve_device("auto").type != "cpu"
    res = eval_command(CKPT, episodes=2, batch_size=2, baselines=False, device="auto")
    ref = eval_command(CKPT, episodes=2, batch_size=2, baselines=False, device="cpu")
    if resolve_device("auto").type == "cpu":
        assert res["lgtc-ippo"]["per_episode"] == ref["lgtc-ippo"]["per_episode"]
