"""``lgtc experiment adapt-seeds``: merging suite summaries of the same episodes, the targets
over seeds, and the command writing them into a results file."""

from __future__ import annotations

import json

import pytest

from lgtc.cli import main
from lgtc.experiments import adapt_seeds as seeds


def _m(rate: float, median: float | None, demand: float, wall: float = 1.0) -> dict:
    return {"recover_rate": rate, "recover_median_s": median, "recover_served_rate": rate,
            "demand_after_over_expert": demand, "wall_s": wall, "cpu_s": wall}  # fmt: skip


def _summary(methods: dict, args: dict | None = None) -> dict:
    return {"args": args or {"episodes": 100}, "scenarios": {"loss": methods}}


def test_merge_keeps_every_method_and_checks_the_expert():
    expert = _m(1.0, 0.25, 1.0)
    a = _summary({"expert": expert, "r-s0": _m(0.9, 0.5, 0.95)})
    b = _summary({"expert": {**expert, "wall_s": 9.0}, "r-s1": _m(0.97, 0.4, 0.92)})
    merged = seeds.merge([a, b])
    assert set(merged["scenarios"]["loss"]) == {"expert", "r-s0", "r-s1"}  # timings may differ
    res = seeds.by_recipe(merged)
    assert res["r"]["loss"]["seeds"] == 2
    assert res["r"]["loss"]["recover_rate"] == {"mean": pytest.approx(0.935), "worst": 0.9}
    assert res["r"]["targets"] == {"recover_rate_ge_0.95": False, "median_le_3s": True,
                                   "demand_after_ge_0.9": True}  # fmt: skip
    with pytest.raises(ValueError, match="'expert' has two different results"):
        seeds.merge([a, _summary({"expert": _m(0.99, 0.25, 1.0)})])
    with pytest.raises(ValueError, match="different suites"):
        seeds.merge([a, _summary({"expert": expert}, {"episodes": 50})])


def test_a_seed_never_re_covering_fails_the_median_target():
    s = _summary({"r-s0": _m(0.96, 0.5, 0.95), "r-s1": _m(0.4, None, 0.95)})
    row = seeds.by_recipe(s)["r"]
    assert row["loss"]["recover_median_s"] == {"worst": None, "never_seeds": 1}
    assert not row["targets"]["median_le_3s"] and not row["targets"]["recover_rate_ge_0.95"]


def test_a_training_run_is_read_at_its_last_row_against_15_cpu_minutes(tmp_path):
    f = tmp_path / "progress.csv"
    f.write_text("iteration,env_steps,wall_s,cpu_s\n1,6144,10.0,9.0\n2,12288,960.0,906.0\n")
    label, r = seeds.training_run(f"gp-s0={f}")
    assert label == "gp-s0" and (r["iterations"], r["env_steps"]) == (2, 12288)
    assert (r["cpu_min"], r["wall_min"], r["le_15_cpu_min"]) == (15.1, 16.0, False)
    f.write_text("iteration,env_steps,wall_s,cpu_s\n1,6144,10.0,900.0\n")
    assert seeds.training_run(f"x={f}")[1]["le_15_cpu_min"]  # 15.0 CPU-min holds
    with pytest.raises(ValueError, match="LABEL=PATH"):
        seeds.training_run(str(f))


def test_the_command_merges_into_a_results_file_keeping_its_other_keys(tmp_path, capsys):
    a, b, into = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "adapt.json"
    a.write_text(json.dumps(_summary({"expert": _m(1.0, 0.25, 1.0), "r-s0": _m(0.96, 0.5, 0.95)})))
    b.write_text(json.dumps(_summary({"r-s1": _m(0.98, 2.5, 0.91)})))
    into.write_text(json.dumps({"scenarios": {"kept": True}}))
    progress = tmp_path / "progress.csv"
    progress.write_text("iteration,env_steps,wall_s,cpu_s\n1,6144,60.0,600.0\n")
    main(["experiment", "adapt-seeds", str(a), str(b), "--into", str(into),
          "--training", f"r-s0={progress}"])  # fmt: skip
    doc = json.loads(into.read_text())
    assert doc["scenarios"] == {"kept": True}
    assert doc["seeds"]["source"] == [str(a), str(b)]
    r = doc["seeds"]["recipes"]["r"]
    assert r["loss"]["seeds"] == 2 and r["loss"]["recover_rate"]["worst"] == 0.96
    assert r["targets"] == {"recover_rate_ge_0.95": True, "median_le_3s": True,
                            "demand_after_ge_0.9": True}  # fmt: skip
    assert doc["training"]["runs"]["r-s0"]["cpu_min"] == 10.0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last == {"expert": doc["seeds"]["recipes"]["expert"]["targets"], "r": r["targets"]}
    with pytest.raises(SystemExit) as e:
        main(["experiment", "adapt-seeds", str(a), "--training", "no-equals-sign"])
    assert e.value.code == 2
