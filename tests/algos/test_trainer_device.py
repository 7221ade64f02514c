"""The trainers' device (``RunConfig.device``, issue 22.3) on the CPU: 'auto' trains bit for bit
as 'cpu' where there is no CUDA (PPO with the teacher, SAC with the QMIX mixer), every tensor of
a trainer lives on the device, bad values are refused naming the field, CUDA asked where there
is none is refused before the run directory is made, and a checkpoint of a run on another
device loads on the CPU."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from lgtc.algos import RunConfig
from lgtc.algos.config import load_train_config
from lgtc.algos.runner import iterate, load_trainer, make_trainer, save_trainer, train
from lgtc.cli import main
from lgtc.configio import to_dict
from lgtc.eval.policy import load_networks
from lgtc.validation import resolve_device

NO_CUDA = not torch.cuda.is_available()
#: Logged columns that are times, not results.
TIMES = {"steps_per_s", "collect_s", "update_s", "wall_s", "cpu_s"}


def _on(cfg, device: str):
    return replace(cfg, run=replace(cfg.run, device=device))


def _train_twice(cfg) -> tuple[list[dict], dict[str, torch.Tensor]]:
    tr = make_trainer(cfg)
    logs = [{k: v for k, v in iterate(tr).items() if k not in TIMES} for _ in range(2)]
    tensors, _ = tr.state_dict()
    return logs, tensors


#: State tensors that are CPU ones on any device: the generators' states, counters, and Adam's
#: step counts (torch keeps them on the CPU unless the optimizer is ``capturable``).
ON_CPU = ("trainer.gen", "trainer.torch_rng", "trainer.grad_steps", "replay.ptr_size")


def _devices(tr) -> set[str]:
    """The device types of every tensor of a trainer's state and of its live buffers."""
    tensors, _ = tr.state_dict()
    kept = {k: t for k, t in tensors.items() if k not in ON_CPU and not k.endswith(".step")}
    out = {t.device.type for t in kept.values()}
    out |= {p.device.type for p in tr.policy.parameters()}
    if hasattr(tr, "replay"):
        out |= {t.device.type for t in tr.replay.store.values()}
    return out


@pytest.mark.parametrize(
    ("algo", "kw"),
    [("lgtc-ippo", {"teacher": "expert"}), ("qmix-sac", {})],
    ids=["ppo-guided", "qmix-sac"],
)
def test_auto_trains_as_cpu_bit_for_bit(tiny_config, tmp_path, algo, kw):
    cfg = tiny_config(tmp_path, algo, total=2 * 64, **kw)
    logs_cpu, t_cpu = _train_twice(_on(cfg, "cpu"))
    logs_auto, t_auto = _train_twice(_on(cfg, "auto"))
    if NO_CUDA:  # same device: identical losses, parameters and state
        assert logs_auto == logs_cpu
        assert set(t_auto) == set(t_cpu)
        for k in t_cpu:
            assert torch.equal(t_auto[k].cpu(), t_cpu[k]), k
    loss = "policy_loss" if algo == "lgtc-ippo" else "q_loss"
    assert loss in logs_cpu[-1]  # the update ran (SAC: past learning_starts)


@pytest.mark.parametrize("algo", ["lgtc-ippo", "vdn-sac"])
def test_every_tensor_of_the_trainer_is_on_the_device(tiny_config, tmp_path, algo):
    tr = make_trainer(_on(tiny_config(tmp_path, algo, total=64), "auto"))
    iterate(tr)
    assert tr.device == resolve_device("auto")
    assert _devices(tr) == {tr.device.type}


def test_bad_devices_are_refused_naming_the_field(tiny_config, tmp_path):
    for bad in ("gpu", "CUDA", "cuda:x", "cuda:", 0, None):
        with pytest.raises(ValueError, match=r"RunConfig\.device=.* accepted values are 'cpu'"):
            RunConfig(device=bad)  # type: ignore[arg-type]
    for ok in ("cpu", "cuda", "cuda:1", "auto"):  # valid names; the machine is checked later
        assert RunConfig(device=ok).device == ok
    if NO_CUDA:
        cfg = _on(tiny_config(tmp_path / "run"), "cuda")
        for build in (lambda: make_trainer(cfg), lambda: train(cfg)):
            with pytest.raises(ValueError, match=r"RunConfig\.device='cuda': CUDA is not"):
                build()
        assert not (tmp_path / "run").exists()  # refused before the run directory is made


def test_configs_without_the_field_load_as_cpu_and_auto_round_trips(tiny_config, tmp_path):
    cfg = tiny_config(tmp_path)
    old = to_dict(cfg)
    del old["run"]["device"]  # a config written before the field
    assert load_train_config(old) == cfg and cfg.run.device == "cpu"
    auto = _on(cfg, "auto")
    assert load_train_config(json.loads(json.dumps(to_dict(auto)))) == auto


def test_a_checkpoint_of_another_device_loads_on_the_cpu(tiny_config, tmp_path):
    cfg = _on(tiny_config(tmp_path, total=64), "auto")
    tr = make_trainer(cfg)
    iterate(tr)
    tr.cfg = _on(cfg, "cuda")  # as written by a run on a GPU: CPU tensors, device 'cuda'
    path = save_trainer(tr, tmp_path, wall_s=0.0)
    nets = load_networks(path)  # the networks, on the CPU, whatever the run's device
    assert nets.cfg.run.device == "cuda" and {p.device.type for p in nets.policy.parameters()} == {"cpu"}  # fmt: skip
    back, _ = load_trainer(path, _on(cfg, "cpu"))  # the trainer, resumed on the CPU
    want, got = tr.state_dict()[0], back.state_dict()[0]
    assert set(got) == set(want)
    for k, v in want.items():
        assert torch.equal(got[k].cpu(), v.cpu()), k
    if NO_CUDA:
        with pytest.raises(ValueError, match=r"RunConfig\.device='cuda': CUDA is not"):
            load_trainer(path)


def test_train_command_takes_run_device_auto(tmp_path, tiny_flags, capsys):
    run = tmp_path / "run"
    main(["train", "--run.total-steps", "32", "--run.device", "auto", "--run-dir", str(run),
          "--no-tensorboard", *tiny_flags])  # fmt: skip
    assert json.loads((run / "config.json").read_text())["run"]["device"] == "auto"
    assert "1 iterations, 32 env steps" in capsys.readouterr().out
