"""Fixtures of every test: one torch thread (the ops are small, and on a small shared machine
OpenMP's thread hand-offs cost milliseconds per op), a builder of tiny training configs, and
the ``lgtc train`` flags of a tiny task.

Under pytest-xdist (``make test``: ``-n auto --dist loadgroup``) the tests of a module that
uses a module-scoped fixture (a trained run, a local Ray) run on one worker, so that the
fixture is built once, and the deploy tests all on one worker, one after the other; every
other test goes to whichever worker is free. Each worker has its
own ``tmp_path`` root: no two tests write the same path."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch

from lgtc.algos import PPOConfig, RunConfig, SACConfig, TrainConfig
from lgtc.env import EnvConfig
from lgtc.models import ModelConfig


def _grid_kernel() -> bool:
    """Whether this CPU's torch norm is the distance kernel's bit for bit (float32 and
    float64): where it is not (no FMA, e.g. ``ATEN_CPU_CAPABILITY=default``) the env keeps its
    dense distances, graph and ``S`` and never takes the grid or the neighbour lists
    (docs/design.md, "Swarm scale")."""
    from lgtc.env.graph import _kernel_is_norm

    return _kernel_is_norm(torch.float32) and _kernel_is_norm(torch.float64)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """xdist groups: the deploy tests form one (no two multi-process runtimes, each with its
    loopback endpoints and agent processes, at once), and the tests of any other module with a
    module-scoped fixture one per module. Tests marked ``grid_kernel`` (they compare the grid's
    or the lists' path with the dense one) are skipped on a CPU where that path is off."""
    if any(item.get_closest_marker("grid_kernel") for item in items) and not _grid_kernel():
        skip = pytest.mark.skip(reason="this CPU's torch norm is not the kernel's: no grid path")
        for item in items:
            if item.get_closest_marker("grid_kernel"):
                item.add_marker(skip)
    for item in items:
        path = item.nodeid.split("::")[0]
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info is not None else ()
        if path.startswith("tests/deploy/"):
            item.add_marker(pytest.mark.xdist_group("tests/deploy"))
        elif any(d[-1].scope == "module" for d in defs if d):
            item.add_marker(pytest.mark.xdist_group(path))


@pytest.fixture
def tiny_flags() -> list[str]:
    """``lgtc train`` flags of a tiny task and network (3 agents, 2 consumers, 12-step episodes,
    2 environments, 32-transition iterations), single-threaded, no progress bar."""
    return [
        "--env.n-agents", "3", "--env.n-consumers", "2", "--env.n-kinds", "2",
        "--env.kinds-per-consumer", "1", "--env.max-steps", "12", "--model.n-kinds", "2",
        "--model.feat-dim", "8", "--model.state-dim", "4", "--model.encoder-hidden", "8",
        "--model.hidden", "16", "--run.num-envs", "2", "--run.iteration-steps", "32",
        "--ppo.batch-size", "2", "--ppo.chunk-len", "4", "--ppo.epochs", "1",
        "--no-progress", "--threads", "1",
    ]  # fmt: skip


@pytest.fixture(autouse=True)
def single_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture
def tiny_config() -> Callable[..., TrainConfig]:
    """A builder of small, fast training configs: ``tiny_config(run_dir, algo, total, **kw)``
    (3 agents, 2 consumers, 12-step episodes, 4 environments, 64-transition iterations; ``kw``
    replaces any other ``TrainConfig`` field)."""

    def make(
        run_dir: Path | str, algo: str = "lgtc-ippo", total: int = 3 * 64, **kw: Any
    ) -> TrainConfig:
        base: dict[str, Any] = dict(
            algo=algo,
            env=EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1),
            model=ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,)),
            run=RunConfig(total_steps=total, num_envs=4, iteration_steps=64),
            ppo=PPOConfig(batch_size=4, chunk_len=4, epochs=2),
            sac=SACConfig(buffer_size=100, batch_size=8, learning_starts=24),
            seed=3, run_dir=str(run_dir), checkpoint_every=1, tensorboard=False, progress=False,
        )  # fmt: skip
        return TrainConfig(**{**base, **kw})

    return make
