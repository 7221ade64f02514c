"""``lgtc experiment compare`` reproduces the evaluations recorded before the refactor of
issue 11 (``data/compare_golden.json``, made at the commit it names, on one machine).

Every setting is spelled out, defaults included, so that a later change of a default does not
change this run.

The recording is compared within ``ATOL``, not bit for bit: torch's CPU kernels round
differently on another instruction set (AVX-512, AVX2, the scalar ``default`` kernels, arm64's
NEON), and a 1,600-step training run carries those last-bit differences into its evaluations.
Measured on an AMD EPYC (AVX2) against the recording: LGTC-IPPO's figures differ by at most
4.3e-7 and QMIX-SAC's by at most 2.9e-5 (its replay updates amplify rounding more); under
``ATEN_CPU_CAPABILITY=default`` by at most 4.5e-4 (QMIX-SAC's return per agent at 1,600 steps).
``ATOL = 5e-3`` is ten times the largest of these, and still a small fraction of what the
figures move when the training changes (QMIX-SAC's return per agent moves by 0.4 from its
evaluation at 448 steps to the one at 1,600). ``.ci/run`` reruns this test under ``ATEN_CPU_CAPABILITY=default``
(``make test-isa``, the ``recorded`` marker), so a second instruction set is exercised on every
machine.

Exact equality holds, and is tested, where it should: on one machine with one torch, two runs
of the same job give the same floats (``test_compare.py``: worker processes against one
process, an extended run against its first segment; ``tests/algos/test_checkpoint_resume.py``:
a resumed run against an uninterrupted one)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from lgtc.algos import PPOConfig, RunConfig, SACConfig
from lgtc.env import EnvConfig
from lgtc.experiments.compare import CompareArgs, run_compare
from lgtc.models import ModelConfig

#: Absolute tolerance on every recorded figure (see the module docstring for the measurements).
ATOL = 5e-3
GOLDEN = Path(__file__).parent / "data" / "compare_golden.json"
METRICS = ("return_per_agent", "return_per_agent_std", "demand_satisfied",
           "demand_satisfied_std", "collisions", "collisions_std")  # fmt: skip
ENV = EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=20, kinds_per_consumer=1,
                consumer_radius=0.3)  # fmt: skip
MODEL = ModelConfig(
    dim=2, n_kinds=2, variant="lgtc", encoder="paper", feat_dim=16, state_dim=8, encoder_hidden=16,
    unfolds=1,
    ode_step=0.5, leak_dominates_coupling=True, hidden=(32,), activation="tanh",
    consumer_pool="sum", v_max=1.0, log_std_mode="param", log_std_init=-0.5, log_std_min=-5.0,
    log_std_max=1.0, vector_value_hidden=64, reg_rate_margin=0.1, reg_tau_margin=0.0,
    reg_sharpness=10.0,
)  # fmt: skip
RUN = RunConfig(total_steps=1600, num_envs=4, iteration_steps=64)
PPO = PPOConfig(
    batch_size=4, chunk_len=4, epochs=2, gamma=0.99, lam=0.95, clip=0.2,
    lr=1e-3, max_grad_norm=0.5, reg_alpha=0.1, ent_coef=0.0, norm_adv=True, target_kl=None,
)  # fmt: skip
SAC = SACConfig(
    buffer_size=100, batch_size=8, grad_steps=1, learning_starts=24, gamma=0.99, lr=2e-4,
    max_grad_norm=0.5, polyak=0.005, alpha=0.01, auto_alpha=False, target_entropy=None,
    mix_hidden=(32, 32), mix_hyper_hidden=64,
)  # fmt: skip


@pytest.mark.recorded
def test_compare_matches_the_recorded_run(tmp_path):
    torch.set_num_threads(1)
    args = CompareArgs(
        algos=("lgtc-ippo", "qmix-sac"), seeds=1, first_seed=0, eval_every=400, eval_episodes=4,
        eval_seed=100_000, eval_batch=3, env=ENV, model=MODEL, run=RUN, ppo=PPO, sac=SAC,
        threads=1, workers=1, keep_checkpoints=False,
    )  # fmt: skip
    runs = run_compare(args, tmp_path)
    golden = json.loads(GOLDEN.read_text())["evals"]
    got = {
        algo: [
            {"env_steps": e["env_steps"], **{k: e[k] for k in METRICS}} for e in recs[0]["evals"]
        ]
        for algo, recs in runs.items()
    }
    assert [e["env_steps"] for e in golden["lgtc-ippo"]] == [0, 448, 832, 1216, 1600]
    assert any(e["demand_satisfied"] > 0 for e in golden["qmix-sac"])  # not a degenerate run
    assert got.keys() == golden.keys()
    for algo, evals in golden.items():
        assert [e["env_steps"] for e in got[algo]] == [e["env_steps"] for e in evals]
        for g, want in zip(got[algo], evals):
            for k in METRICS:
                assert g[k] == pytest.approx(want[k], rel=0, abs=ATOL), (algo, g["env_steps"], k)
