"""The table of methods: each row's fields are what the trainers do, rows are validated, and no
other source file tests a method's name."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from lgtc.algos import ALGOS, AlgoSpec, Trainer, algo_spec
from lgtc.algos.mixers import QMixer, VDNMixer
from lgtc.algos.registry import TRAINER_NAMES, learned_reward, team_reward
from lgtc.algos.runner import TRAINERS, iterate, make_trainer

SRC = Path(__file__).parents[2] / "src" / "lgtc"
MIXER_CLASS = {"vdn": VDNMixer, "qmix": QMixer}


@pytest.mark.parametrize("algo", list(ALGOS))
def test_each_row_is_what_its_trainer_builds(tmp_path, tiny_config, algo):
    spec = ALGOS[algo]
    tr = make_trainer(tiny_config(tmp_path, algo, total=64))
    assert isinstance(tr, Trainer) and type(tr) is TRAINERS[spec.trainer]
    assert tr.policy.cfg.variant == spec.variant and tr.policy.head == "policy"
    if spec.trainer == "ppo":
        assert tr.value.head == spec.value_head
    else:
        assert {tr.value["q1"].head, tr.value["q2"].head} == {"soft_q"}
        assert isinstance(tr.value["mixer"], MIXER_CLASS[spec.mixer])
    logs = iterate(tr)
    assert set(tr.log_fields) & set(logs)  # the trainer's own columns are logged
    if spec.trainer == "ppo":
        assert (logs["regularizer"] > 0) == spec.regularizer


def test_rows_are_validated():
    good = dict(name="x", label="X", trainer="ppo", variant="ippo", value_head="value",
                regularizer=False, mixer=None, reward="agent", squash=False)  # fmt: skip
    AlgoSpec(**good)
    for bad, field in (
        ({"trainer": "dqn"}, "trainer"),
        ({"value_head": "soft_q"}, "value_head"),  # not a PPO critic
        ({"regularizer": True}, "regularizer"),  # no LGTC cell to regularize
        ({"mixer": "vdn"}, "mixer"),  # the PPO trainer does not mix
        ({"trainer": "sac", "value_head": "soft_q", "mixer": "qmix"}, "reward"),  # team only
    ):
        with pytest.raises(ValueError, match=f"AlgoSpec.{field}"):
            AlgoSpec(**{**good, **bad})
    with pytest.raises(ValueError, match=r"accepted values are .*lgtc-ippo"):
        algo_spec("mappo")
    assert set(TRAINERS) == set(TRAINER_NAMES)  # every kind of trainer has its class
    assert [s.label for s in ALGOS.values()] == ["LGTC-IPPO", "IPPO", "MOMAPPO", "VDN-SAC", "QMIX-SAC"]  # fmt: skip


def test_learned_reward_is_the_agents_own_or_the_team_mean():
    r = torch.tensor([[1.0, 3.0], [0.0, -2.0]])
    assert torch.equal(learned_reward(r, "agent"), r)
    assert torch.equal(learned_reward(r, "team"), torch.tensor([[2.0, 2.0], [-1.0, -1.0]]))
    assert torch.equal(team_reward(r), torch.tensor([2.0, -1.0]))


def test_no_source_file_compares_a_method_name():
    names = "|".join(re.escape(n) for n in ALGOS)
    quoted = rf"[\"'](?:{names})[\"']"
    compare = re.compile(rf"(==|!=|\bin)\s*\(?\s*{quoted}|{quoted}\s*(==|!=)")
    hits = [
        f"{p.relative_to(SRC)}:{i}: {line.strip()}"
        for p in SRC.rglob("*.py")
        if p.name != "registry.py"
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if compare.search(line)
    ]
    assert hits == []
