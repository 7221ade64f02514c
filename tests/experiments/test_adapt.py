"""The adaptation suite (``lgtc.experiments.adapt``): its metrics on hand-made timelines and on
scripted policies (one re-covers every event, one never does), its outputs, and a training
run with events that resumes bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lgtc.algos.runner import train
from lgtc.control.expert import Expert
from lgtc.env import EnvConfig, ResourceEnv
from lgtc.experiments.adapt import AdaptArgs, collect, recover_time, summarize
from lgtc.experiments.adapt_report import SERVED_KEYS, SUMMARY_KEYS, adapt_summary, adapt_table
from lgtc.experiments.common import coverage, served


def _line(*cols: str) -> np.ndarray:
    """``fine [T, M]`` from one string per consumer ('1' fine, '0' not)."""
    return np.array([[c == "1" for c in col] for col in cols]).T


def test_recover_time_counts_only_the_consumers_the_expert_re_covers():
    expert = _line("11100111", "11111111", "11000000")  # re-covers 0 (at step 5) and 1, not 2
    dt, hold = 0.5, 2
    # A method that re-covers 0 and 1 together from step 6 on: 3 steps after the event at 3.
    t, vacuous, lost, _ = recover_time(
        _line("11100011", "11111111", "00000000"), expert, 3, dt, hold
    )
    assert (t, vacuous, lost) == (1.5, False, True)
    *_, before = recover_time(_line("11100011", "11111111", "0" * 8), expert, 3, dt, hold)
    assert before  # both were fine at step 2
    *_, before = recover_time(_line("10000011", "11111111", "0" * 8), expert, 3, dt, hold)
    assert not before  # consumer 0 was not
    # Never: consumer 1 is lost for good (consumer 2, which the expert drops too, is ignored).
    t, *_ = recover_time(_line("11111111", "11110000", "11111111"), expert, 3, dt, hold)
    assert t is None
    # Covered through the event: 0 s, and the event uncovered nothing.
    fine = _line("1" * 8, "1" * 8, "0" * 8)
    assert recover_time(fine, expert, 3, dt, hold) == (0.0, False, False, True)
    # A short blink does not count as re-covered (hold = 2 steps); a run to the end does.
    t, *_ = recover_time(_line("11101001", "11111111", "00000000"), expert, 3, dt, hold)
    assert t == 2.0
    # The expert re-covers nothing: vacuous.
    fine, expert = _line("00000000"), _line("11100000")
    assert recover_time(fine, expert, 3, dt, hold) == (0.0, True, False, True)


class _FrozenAfterEvent:
    """The expert until the event, then every agent holds still: never re-covers."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.expert = Expert(cfg)

    def __call__(self, env: ResourceEnv, obs) -> torch.Tensor:
        u = self.expert(env, obs)
        after = (env.steps >= env.event_step).view(-1, 1, 1)
        return torch.where(after, torch.zeros_like(u), u)


def _scene_cfg() -> EnvConfig:
    # One persistent kind, 4 agents for 3 consumers: the expert parks one alone at two of them,
    # so the 'covering' loss uncovers a consumer that the spare agent can re-cover.
    return EnvConfig(
        n_agents=4, n_consumers=3, n_kinds=1, modes=(1,), kinds_per_consumer=1,
        max_steps=160, event_kinds=("loss",), event_window=(0.5, 0.55),
    )  # fmt: skip


def test_a_policy_that_re_covers_scores_1_and_one_that_never_does_scores_0():
    cfg, E = _scene_cfg(), 8
    runs = {
        "expert": collect(cfg, Expert(cfg), E, 5, E),
        "again": collect(cfg, Expert(cfg), E, 5, E),
        "frozen": collect(cfg, _FrozenAfterEvent(cfg), E, 5, E),
    }
    s = summarize(runs, cfg.dt, 20)
    assert s["expert"]["events"] == E and s["frozen"]["events"] == E
    assert s["expert"]["recover_rate"] == 1.0 and s["again"]["recover_rate"] == 1.0
    assert s["again"]["recover_times_s"] == s["expert"]["recover_times_s"]
    assert s["frozen"]["recover_rate"] == 0.0
    assert s["frozen"]["recover_median_s"] is None and s["frozen"]["uncovered_by_event"] == 1.0
    assert s["frozen"]["covered_before"] == 1.0  # it lost coverage, it did not lack it
    assert s["expert"]["recover_median_s"] > 0  # the events did uncover a consumer
    assert s["expert"]["demand_after_over_expert"] == 1.0
    assert s["frozen"]["demand_after_over_expert"] < 1.0  # the lost consumer stays unserved
    # demand after the event: 3 consumers' persistent demand, one left uncovered for good
    assert 0 < s["frozen"]["demand_after"] < s["expert"]["demand_after"] <= 1.0 + 1e-9
    res = {
        "checkpoints": {}, "args": {},
        "scenarios": {"loss": {"n_agents": 4, "n_consumers": 3, "steps": 160, "methods": s}},
    }  # fmt: skip
    table = adapt_table(res)
    assert "| loss | frozen | 8 | 0.00 | never |" in table
    for m in s.values():
        m.update(wall_s=1.0, cpu_s=1.0)
    summary = adapt_summary(res)["scenarios"]["loss"]["frozen"]
    assert set(summary) == set(SUMMARY_KEYS + SERVED_KEYS) and summary["recover_rate"] == 0.0
    # every agent carries the one kind: served coverage is coverage here
    assert s["expert"]["recover_served_rate"] == 1.0 and s["frozen"]["recover_served_rate"] == 0.0
    assert "| 0.00 (never) |" in table


def test_served_coverage_needs_an_agent_with_a_kind_the_consumer_requires():
    cfg = EnvConfig(n_agents=2, n_consumers=2, n_kinds=2, modes=(1, 1), kinds_per_consumer=1)
    env = ResourceEnv(cfg, batch_size=1, seed=0)
    env.reset(seed=0)
    with torch.no_grad():
        env.consumer_pos[0] = torch.tensor([[0.0, 0.0], [0.8, 0.8]])
        env.demand0[0] = torch.tensor([[0.5, 0.0], [0.0, 0.5]])
        env.pos[0] = torch.tensor([[0.0, 0.0], [0.8, 0.8]])  # one agent at each consumer
        env.supply[0] = torch.tensor([[0.0, 0.0], [0.0, 0.3]])  # agent 0 carries nothing
    needs, covered = coverage(env)
    assert covered[0].tolist() == [True, True]
    assert served(env)[0].tolist() == [False, True]
    assert needs[0].tolist() == [True, True]


def test_bad_suite_settings_are_refused():
    with pytest.raises(ValueError, match=r"AdaptArgs\.scenarios"):
        AdaptArgs(scenarios=("lost",))
    with pytest.raises(ValueError, match=r"AdaptArgs\.episodes"):
        AdaptArgs(episodes=1)


def test_a_training_run_with_events_resumes_bit_for_bit(tiny_config, tmp_path):
    env = EnvConfig(
        n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1,
        event_kinds=("drain", "loss", "loss2", "join", "demand"), event_window=(0.2, 0.8),
    )  # fmt: skip
    full = train(tiny_config(tmp_path / "full", total=4 * 64, env=env))
    part = tmp_path / "part"
    train(tiny_config(part, total=2 * 64, env=env))
    resumed = train(resume=part, extend_to=4 * 64)
    for a, b in zip(full.policy.parameters(), resumed.policy.parameters()):
        assert torch.equal(a, b)
    ea, eb = full.env, resumed.env
    for k in ("pos", "active", "event_step", "event_kind", "event_agents", "demand0"):
        assert torch.equal(getattr(ea, k), getattr(eb, k))
    assert (ea.event_kind >= 0).all()  # every training episode has an event


def test_the_suite_runs_the_auction_and_with_cbf_every_method_filtered():
    from lgtc.experiments.adapt import run_adapt

    a = AdaptArgs(scenarios=("loss",), episodes=2, steps=40, batch_size=2, cbf=True)
    res = run_adapt(("docs/results/checkpoints/lgtc-ippo-guided-s2",), a, verbose=False)
    methods = res["scenarios"]["loss"]["methods"]
    names = {"expert", "heuristic", "auction", "lgtc-ippo-guided-s2"}
    assert set(methods) == names | {f"{n}+cbf" for n in names}
    for n in names:
        assert methods[f"{n}+cbf"]["collisions"] == 0
    assert methods["auction"]["events"] == 2
