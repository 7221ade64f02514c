"""Ray: ``experiment compare --ray`` gives the runs of ``--workers``, and ``lgtc sweep`` runs
Ray Tune trials whose reported demand satisfied is that of training and evaluating the trial's
config directly. A local Ray bound to 127.0.0.1, without the dashboard: no traffic leaves the
loopback range."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

pytest.importorskip("ray", reason="the Ray sweeps need the lgtc[ray] extra")

from test_compare import ARGS, _untimed

from lgtc.algos.runner import train
from lgtc.cli import main, parse_train
from lgtc.eval.distributed import start_ray, stop_ray
from lgtc.eval.policy import evaluator
from lgtc.experiments.compare import compare_command
from lgtc.experiments.sweep import trial_config


@pytest.fixture
def tiny(tiny_flags) -> list[str]:
    return [*tiny_flags, "--run.total-steps", "64", "--logger", "csv", "--algo", "ippo"]


@pytest.fixture(scope="module")
def local_ray():
    import ray

    started = start_ray("local", num_cpus=2)
    assert ray.util.get_node_ip_address() == "127.0.0.1"
    assert ray.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    yield
    stop_ray(started)


def test_compare_on_ray_gives_the_runs_of_workers(local_ray, tmp_path):
    algos = ("ippo", "lgtc-ippo")
    args = replace(ARGS, algos=algos)
    compare_command(replace(args, workers=2), out=str(tmp_path / "w"))
    compare_command(replace(args, ray="local", workers=2), out=str(tmp_path / "r"))
    for algo in algos:
        a = json.loads((tmp_path / "w" / "runs" / f"{algo}_s0.json").read_text())
        b = json.loads((tmp_path / "r" / "runs" / f"{algo}_s0.json").read_text())
        assert len(a["evals"]) == 3 and _untimed(a["evals"]) == _untimed(b["evals"])
        assert b["complete"]
    assert (tmp_path / "r" / "compare.png").is_file()


def test_sweep_reports_each_trials_final_demand_satisfied(local_ray, tmp_path, capsys, tiny):
    out = tmp_path / "sweep"
    main(["sweep", "--grid", "ppo.lr=1e-4,1e-2", "--seeds", "2", "--eval-episodes", "3",
          "--eval-seed", "7", "--out", str(out), "--workers", "2", *tiny])  # fmt: skip
    rec = json.loads((out / "sweep.json").read_text())
    trials = rec["trials"]
    assert sorted((t["values"]["ppo.lr"], t["values"]["seed"]) for t in trials) == [
        ("1e-2", 0), ("1e-2", 1), ("1e-4", 0), ("1e-4", 1)]  # fmt: skip
    assert all("error" not in t and t["metrics"]["env_steps"] == 64 for t in trials)
    # A trial's figure is that of training and evaluating its config directly.
    t = next(t for t in trials if t["values"] == {"ppo.lr": "1e-2", "seed": 1})
    values = {"ppo.lr": "1e-2", "seed": 1, "run_dir": str(tmp_path / "direct")}
    cfg = trial_config(parse_train(tiny)[0].cfg, values)
    direct = evaluator(3, 7)(train(cfg))
    assert t["metrics"]["demand_satisfied"] == pytest.approx(direct["demand_satisfied"], abs=1e-12)
    table = (out / "sweep.md").read_text()
    assert "| ppo.lr | seed | demand satisfied | return / agent |" in table
    assert table in capsys.readouterr().out


def test_random_search_draws_reproducibly(local_ray, tmp_path, tiny):
    from lgtc.experiments.sweep import run_sweep, sweep_parser

    base = parse_train(tiny)[0].cfg
    kw = ["--random", "ppo.lr=loguniform:1e-4:1e-2", "--random", "ppo.clip=choice:0.1,0.3",
          "--samples", "2", "--eval-episodes", "2", "--workers", "2"]  # fmt: skip
    a = run_sweep(base, sweep_parser().parse_args([*kw, "--out", str(tmp_path / "a")]))
    b = run_sweep(base, sweep_parser().parse_args([*kw, "--out", str(tmp_path / "b")]))
    lrs = [float(t["values"]["ppo.lr"]) for t in a]
    assert len(a) == 2 and all(1e-4 <= x <= 1e-2 for x in lrs) and lrs[0] != lrs[1]
    assert [t["values"] for t in a] == [t["values"] for t in b]
    assert [t["metrics"]["demand_satisfied"] for t in a] == [
        t["metrics"]["demand_satisfied"] for t in b
    ]
    with pytest.raises(ValueError, match="loguniform"):
        bad = ["--random", "ppo.lr=normal:0:1", "--out", str(tmp_path / "c")]
        run_sweep(base, sweep_parser().parse_args(bad))
