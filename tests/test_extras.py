"""The optional paths live in extras: without the extra, asking for the path fails with an
error naming it (the package's absence is simulated by hiding it from the import system)."""

from __future__ import annotations

import importlib
import sys

import pytest
import torch


def hide(monkeypatch, *modules: str) -> None:
    """Make ``import m`` fail for each module (and forget the lgtc modules that hold it)."""
    for m in modules:
        for name in [n for n in sys.modules if n == m or n.startswith(m + ".")] or [m]:
            monkeypatch.setitem(sys.modules, name, None)
    for name in [n for n in sys.modules if n in ("lgtc.assign.scip", "lgtc.env.torchrl", "lgtc.env.pettingzoo")]:  # fmt: skip
        monkeypatch.delitem(sys.modules, name)


def test_scip_without_the_extra_names_it(monkeypatch):
    from lgtc.assign import solve_assignment

    hide(monkeypatch, "pyscipopt")
    so, de = torch.rand(1, 3, 2), torch.rand(1, 2, 2)
    with pytest.raises(ValueError, match=r"method='scip'.*pip install 'lgtc\[scip\]'"):
        solve_assignment(so, de, torch.rand(1, 3, 2), method="scip")
    assert solve_assignment(so, de, torch.rand(1, 3, 2)).assignment.shape == (1, 3)  # exact


def test_mp4_without_the_extra_names_it_and_gif_still_works(monkeypatch, tmp_path):
    from lgtc.control.heuristic import NearestDemandHeuristic
    from lgtc.env import EnvConfig
    from lgtc.eval.animation import record_episode

    hide(monkeypatch, "imageio_ffmpeg")
    cfg = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, kinds_per_consumer=1, max_steps=4)
    with pytest.raises(ValueError, match=r"\.mp4 .*pip install 'lgtc\[mp4\]'"):
        record_episode(cfg, NearestDemandHeuristic(cfg), 0, tmp_path / "a.mp4")
    assert not (tmp_path / "a.mp4").exists()
    rec = record_episode(cfg, NearestDemandHeuristic(cfg), 0, tmp_path / "a.gif")
    assert rec.path.stat().st_size > 0


def test_loggers_and_ray_without_their_extras_name_them(monkeypatch, tiny_config, tmp_path):
    from lgtc.algos.runner import train
    from lgtc.eval.distributed import start_ray

    hide(monkeypatch, "wandb", "mlflow", "ray")
    for name in ("wandb", "mlflow"):
        with pytest.raises(ValueError, match=rf"logger '{name}'.*pip install 'lgtc\[{name}\]'"):
            train(tiny_config(tmp_path / name, "ippo", total=64, logger=f"csv,{name}"))
    with pytest.raises(ValueError, match=r"Ray.*pip install 'lgtc\[ray\]'"):
        start_ray("local")


@pytest.mark.parametrize(("module", "hidden", "extra"), [
    ("lgtc.env.torchrl", "torchrl", "torchrl"), ("lgtc.env.pettingzoo", "pettingzoo", "pettingzoo"),
])  # fmt: skip
def test_interop_modules_without_their_extras_name_them(monkeypatch, module, hidden, extra):
    hide(monkeypatch, hidden)
    with pytest.raises(ImportError, match=rf"pip install 'lgtc\[{extra}\]'"):
        importlib.import_module(module)


def test_the_core_install_is_what_train_and_eval_import():
    """``lgtc train`` / ``lgtc eval`` import none of the extras' packages."""
    import subprocess

    code = (
        "import sys, lgtc.cli, lgtc.algos.runner, lgtc.eval.commands, lgtc.eval.policy;"
        "extras = ('pyscipopt', 'imageio_ffmpeg', 'pettingzoo', 'gymnasium', 'torchrl', "
        "'tensordict', 'ray', 'wandb', 'mlflow');"
        "print(sorted(m for m in extras if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_a_scip_run_without_the_extra_is_refused_before_its_directory_is_made(
    monkeypatch, tiny_config, tmp_path
):
    from dataclasses import replace

    from lgtc.algos.runner import train

    hide(monkeypatch, "pyscipopt")
    cfg = tiny_config(tmp_path / "run", "ippo", total=64)
    cfg = replace(cfg, env=replace(cfg.env, assign_solver="scip"))
    with pytest.raises(ValueError, match=r"assign_solver='scip'.*lgtc\[scip\]"):
        train(cfg)
    assert not (tmp_path / "run").exists()
