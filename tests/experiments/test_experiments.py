"""The paper's experiments end to end at a tiny size: JSON written, figures redrawn from it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lgtc.algos import PPOConfig, RunConfig, TrainConfig
from lgtc.algos.runner import make_trainer, save_trainer
from lgtc.env import EnvConfig
from lgtc.eval.policy import NetPolicy, load_networks
from lgtc.experiments import compare as compare_module
from lgtc.experiments.adapt import AdaptArgs
from lgtc.experiments.clustering import ClusteringArgs, clustering_command, plot_clustering
from lgtc.experiments.common import (
    PolicyStateView,
    StateTracker,
    read_json,
    record,
    snapshot_from_dict,
)
from lgtc.experiments.discharge import DischargeArgs, discharge_command, run_discharge
from lgtc.experiments.discharge_plots import plot_discharge
from lgtc.experiments.reproduce import Budget, replot_command, report_command, run_reproduce
from lgtc.experiments.scaling import ScalingArgs, plot_scaling, scaling_command
from lgtc.models import ModelConfig

TINY_DISCHARGE = {"drain_time_s": 0.5, "duration_s": 1.5, "hold_s": 0.1, "after_s": 0.2}


def _tiny_checkpoint(root: Path, algo: str) -> Path:
    cfg = TrainConfig(
        algo=algo,
        env=EnvConfig(n_agents=3, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1),
        model=ModelConfig(n_kinds=2, feat_dim=16, state_dim=8, encoder_hidden=16, hidden=(32,)),
        run=RunConfig(total_steps=64, num_envs=4, iteration_steps=64),
        ppo=PPOConfig(batch_size=4, chunk_len=4, epochs=1),
        seed=3, run_dir=str(root), tensorboard=False, progress=False,
    )  # fmt: skip
    save_trainer(make_trainer(cfg), root, wall_s=0.0)  # untrained, same checkpoint format
    return root


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    return _tiny_checkpoint(tmp_path_factory.mktemp("lgtc"), "lgtc-ippo")


@pytest.fixture(scope="module")
def ckpt_ippo(tmp_path_factory) -> Path:
    return _tiny_checkpoint(tmp_path_factory.mktemp("ippo"), "ippo")


def _nonempty(p: Path) -> bool:
    return p.is_file() and p.stat().st_size > 1000


def test_load_networks_builds_value_net(ckpt, ckpt_ippo):
    nets = load_networks(ckpt)
    assert nets.value is not None and nets.value.head == "value" and nets.has_state
    assert not load_networks(ckpt_ippo).has_state


def test_trackers_see_the_policy_observations(ckpt):
    nets = load_networks(ckpt)
    pol = NetPolicy(nets.policy)
    trackers = {"view": PolicyStateView(pol), "again": StateTracker(nets.policy)}
    trackers["value"] = StateTracker(nets.value)
    tr = record(nets.cfg.env, pol, 12, seed=5, trackers=trackers, snapshot_steps=(0, 12))
    assert tr.states["view"].shape == (12, 3, 8) and set(tr.snapshots) == {0, 12}
    np.testing.assert_allclose(tr.states["view"], tr.states["again"], atol=1e-6)
    assert np.abs(tr.states["value"]).max() > 0 and np.abs(tr.states["value"]).max() <= 1


def test_scaling_end_to_end_and_replot(ckpt, tmp_path):
    args = ScalingArgs(agents=(3, 4), consumers=(1, 2), trials=2, batch_size=2)
    path = scaling_command(str(ckpt), args, out=str(tmp_path))
    d = read_json(path, "scaling")
    for sweep, key, vals in (("agents", "n_agents", [3, 4]), ("consumers", "n_consumers", [1, 2])):
        s = d["sweeps"][sweep]
        assert set(s["methods"]) == {"lgtc-ippo", "expert", "auction"}
        for rows in s["methods"].values():
            assert [r[key] for r in rows] == vals
            assert all(len(r["per_episode"]["return_per_agent"]) == 2 for r in rows)
            assert all(0 <= r["demand_satisfied"] <= 1 for r in rows)
    assert d["assign_optimal_fraction_min"] == 1.0  # the expert stayed exact at every size
    for f in ("scaling_return.png", "scaling_demand.png", "scaling_collisions.png"):
        (tmp_path / f).unlink()
    files = plot_scaling(path)  # from the JSON alone
    assert len(files) == 3 and all(_nonempty(f) for f in files)
    args = ScalingArgs(agents=(3,), consumers=(2,), trials=2)
    again = read_json(scaling_command(str(ckpt), args, out=str(tmp_path / "b")))
    first = d["sweeps"]["agents"]["methods"]["expert"][0]["per_episode"]
    assert again["sweeps"]["agents"]["methods"]["expert"][0]["per_episode"] == first  # seeded


def test_scaling_large_team_options(ckpt, tmp_path):
    """The swarm sweep's options at small sizes: M = N / 4, 'auto' and 'bounded' Eq. QP with
    the gaps recorded, the expert left out above a size, the heuristic everywhere, short
    episodes; the figures and the report's table from the JSON."""
    args = ScalingArgs(agents=(5, 12), consumers=(2,), trials=2, batch_size=2, steps=4,
                       consumers_per_agent=0.25, assign_solver="auto", expert_max_agents=5,
                       heuristic=True)  # fmt: skip
    d = read_json(scaling_command(str(ckpt), args, out=str(tmp_path)), "scaling")
    s = d["sweeps"]["agents"]
    assert s["fixed"] == {"consumers_per_agent": 0.25} and s["skipped"] == {"expert": [12]}
    sizes = {name: [(r["n_agents"], r["n_consumers"]) for r in rows] for name, rows in s["methods"].items()}  # fmt: skip
    assert sizes == {"lgtc-ippo": [(5, 1), (12, 3)], "expert": [(5, 1)], "heuristic": [(5, 1), (12, 3)],
                     "auction": [(5, 1), (12, 3)]}  # fmt: skip
    assert set(d["sweeps"]["consumers"]["methods"]) == {
        "lgtc-ippo",
        "expert",
        "heuristic",
        "auction",
    }
    rows = [r for sw in d["sweeps"].values() for rs in sw["methods"].values() for r in rs]
    assert all(r["steps"] == 4 and len(r["per_episode"]["demand_satisfied"]) == 2 for r in rows)
    # 'auto' is the exact solver at these sizes: proven optimal, no gap
    assert d["assign_solver"] == "auto" and d["assign_optimal_fraction_min"] == 1.0
    assert d["assign_gap_reset_max"] == 0.0
    assert all(r["assign_gap_abs_max"] == r["assign_gap_reset_mean"] == 0.0 for r in rows)
    assert (d["consumers_per_agent"], d["expert_max_agents"], d["episode_steps"]) == (0.25, 5, 4)
    from lgtc.experiments.report import render_report

    text = render_report({"scaling": d}, tmp_path)
    assert "Sweep over N (M = N / 4)" in text and "| 12 | " in text and "| - | - |" in text
    # the bounded solver at N = 12: its gaps, honestly (the optimum is not always proven)
    args = ScalingArgs(agents=(12,), consumers=(3,), trials=2, batch_size=2, steps=3,
                       assign_solver="bounded", expert=False, heuristic=True, cbf=True)  # fmt: skip
    b = read_json(scaling_command(str(ckpt), args, out=str(tmp_path / "b")), "scaling")
    rows = [r for sw in b["sweeps"].values() for rs in sw["methods"].values() for r in rs]
    assert all(0 <= r["assign_optimal_fraction"] <= 1 for r in rows)
    for k in ("assign_gap_reset", "assign_gap_abs"):
        assert all(0 <= r[f"{k}_mean"] <= r[f"{k}_max"] for r in rows)
    assert 0 <= b["assign_gap_reset_max"] == max(r["assign_gap_reset_max"] for r in rows) < 1
    names = {"lgtc-ippo", "heuristic", "auction"}
    assert set(b["sweeps"]["agents"]["methods"]) == names | {f"{n}+cbf" for n in names}
    for n in names:  # the filter: no pair closer than collision_eps (the start is apart)
        assert all(r["collisions"] == 0 for r in b["sweeps"]["agents"]["methods"][f"{n}+cbf"])
    for bad, field in (({"consumers_per_agent": 1.5}, "consumers_per_agent"),
                       ({"assign_solver": "milp"}, "assign_solver"),
                       ({"expert_max_agents": 0}, "expert_max_agents"), ({"steps": 0}, "steps"),
                       ({"cbf_max_agents": -1}, "cbf_max_agents"),
                       ({"device": "gpu"}, "device")):  # fmt: skip
        with pytest.raises(ValueError, match=f"ScalingArgs.{field}="):
            ScalingArgs(**bad)


def test_scaling_filtered_rows_up_to_a_size(ckpt, tmp_path):
    """``cbf_max_agents``: the filtered rows run up to that N and are listed as skipped above
    it; the unfiltered rows run at every size; the collisions figure is drawn."""
    args = ScalingArgs(agents=(5, 12), consumers=(2,), trials=1, batch_size=1, steps=3,
                       consumers_per_agent=0.25, expert=False, auction=False, cbf=True,
                       cbf_max_agents=5, fixed_agents=8)  # fmt: skip
    path = scaling_command(str(ckpt), args, out=str(tmp_path))
    d = read_json(path, "scaling")
    s = d["sweeps"]["agents"]
    sizes = {name: [r["n_agents"] for r in rows] for name, rows in s["methods"].items()}
    assert sizes == {"lgtc-ippo": [5, 12], "lgtc-ippo+cbf": [5]}
    assert s["skipped"] == {"lgtc-ippo+cbf": [12]} and d["cbf_max_agents"] == 5
    assert d["sweeps"]["consumers"]["skipped"] == {"lgtc-ippo+cbf": [2]}  # its N = 8 > 5
    assert _nonempty(tmp_path / "scaling_collisions.png")


def test_scaling_rejects_bad_sizes(ckpt, tmp_path):
    with pytest.raises(ValueError, match="agents"):
        ScalingArgs(agents=(), trials=1)
    with pytest.raises(ValueError, match="n_agents"):  # N < M at the fixed N of the M sweep
        args = ScalingArgs(agents=(3,), consumers=(20,), trials=1)
        scaling_command(str(ckpt), args, out=str(tmp_path))


def test_clustering_end_to_end(ckpt, tmp_path):
    path = clustering_command(str(ckpt), ClusteringArgs(seed=1, reward_window=4), out=str(tmp_path))
    d = read_json(path, "clustering")
    N = d["n_agents"]
    assert len(d["groups"]) == N and d["n_groups"] == len(set(d["groups"]))
    assert -1 <= d["ari_reward"] <= 1 and -1 <= d["ari_value_state"] <= 1
    assert np.asarray(d["value_projection_ones"]).shape == (d["steps"], N)
    assert 0 <= d["value_state_spread"] <= 2
    assert d["state_note"] is None
    for f in ("clustering_rewards.png", "clustering_states.png"):
        (tmp_path / f).unlink()
    files = plot_clustering(path)
    assert [f.name for f in files] == ["clustering_rewards.png", "clustering_states.png"]
    assert all(_nonempty(f) for f in files)


def test_clustering_without_state_skips_state_plot(ckpt_ippo, tmp_path):
    d = read_json(clustering_command(str(ckpt_ippo), out=str(tmp_path)))
    assert "no LGTC state" in d["state_note"] and "ari_value_state" not in d
    assert _nonempty(tmp_path / "clustering_rewards.png")
    assert not (tmp_path / "clustering_states.png").exists()


def test_discharge_event_at_scheduled_time_and_replot(ckpt, tmp_path):
    path = discharge_command(str(ckpt), DischargeArgs(seed=2, **TINY_DISCHARGE), out=str(tmp_path))
    d = read_json(path, "discharge")
    s = d["drain_step"]
    assert s == 10 and d["steps"] == 30 and d["battery_kind"] == 1 and d["kind_modes"] == [0, 1]
    for name, r in d["runs"].items():
        act = np.asarray(r["active"])  # [T, N], after each step
        a = r["drained_agent"]
        assert act[:s, a].all(), name  # active until the drain...
        assert not act[s:, a].any(), name  # ...disabled from the scheduled step on
        others = np.delete(act, a, axis=1)
        assert others.all(), name  # nobody else lands (no continuous decay)
        assert r["pre_drain_matches_probe"], name
        t = r["reallocation_time_s"]
        assert r["recovered"] == (t is not None)
        assert t is None or 0 <= t <= (d["steps"] - s) * d["dt"]
        assert sorted(int(k) for k in r["snapshots"]) == [s, s + 4, 30]
        before = snapshot_from_dict(r["snapshots"][str(s)])
        after = snapshot_from_dict(r["snapshots"][str(s + 4)])
        assert before.active[a] and not after.active[a]
        assert (np.count_nonzero(before.supply, axis=0) > 0).tolist() == [False, True]
    assert np.asarray(d["runs"]["lgtc-ippo"]["value_projection_ones"]).shape == (30, 5)
    for f in ("discharge_states.png", "discharge_snapshots.png"):
        (tmp_path / f).unlink()
    files = plot_discharge(path)
    assert len(files) == 2 and all(_nonempty(f) for f in files)
    assert [f.name for f in replot_command(str(path), str(tmp_path / "re"))] == [
        "discharge_states.png",
        "discharge_snapshots.png",
    ]
    with pytest.raises(ValueError, match="experiment"):
        (tmp_path / "x.json").write_text('{"experiment": "nope"}')
        replot_command(str(tmp_path / "x.json"))


def test_discharge_given_agent_and_validation(ckpt_ippo, tmp_path):
    args = DischargeArgs(drain_agent=4, cbf=False, expert=False, **TINY_DISCHARGE)
    d = run_discharge(str(ckpt_ippo), args)
    r = d["runs"]["ippo"]
    assert r["drained_agent"] == 4 and r["rule"] == "given"
    assert "value_projection_ones" not in r and "no LGTC state" in d["state_note"]
    with pytest.raises(ValueError, match="drain_time_s"):
        run_discharge(str(ckpt_ippo), DischargeArgs(drain_time_s=2.0, duration_s=1.0))
    with pytest.raises(ValueError, match="supply"):
        run_discharge(str(ckpt_ippo), DischargeArgs(supply=2.0, **TINY_DISCHARGE))
    with pytest.raises(ValueError, match="battery_kind"):
        run_discharge(str(ckpt_ippo), DischargeArgs(battery_kind=5, **TINY_DISCHARGE))
    with pytest.raises(ValueError, match="hold_s"):
        DischargeArgs(hold_s=-1.0)


def test_reproduce_writes_report(ckpt, tmp_path, monkeypatch):
    adapt = AdaptArgs(episodes=2, steps=20, discharge_steps=20, batch_size=2)
    budget = Budget(agents=(3,), consumers=(2,), trials=1, duration_s=1.0, drain_time_s=0.5,
                    adapt=adapt)  # fmt: skip
    compare = tmp_path / "compare_runs"
    (compare / "runs").mkdir(parents=True)
    (compare / "runs" / "ippo_s0.json").write_text(json.dumps({"algo": "ippo"}))

    def plot_compare(out: str, path: str | None = None) -> Path:
        from lgtc.eval.plots import bar_chart

        assert Path(out) == compare
        return bar_chart({"a": 1.0}, None, path)

    def compare_table(out: str, path: str | None = None) -> str:
        return "| method | seeds |\n|---|---|\n| IPPO | 1 |\n"

    with monkeypatch.context() as m:  # stand-ins for the comparison's figure and table
        m.setattr(compare_module, "plot_compare", plot_compare)
        m.setattr(compare_module, "compare_table", compare_table)
        report = run_reproduce(str(ckpt), budget, tmp_path / "rep", compare_dir=compare)
    text = report.read_text()
    for needle in ("Paper Fig. 5", "Paper Fig. 3", "Paper Figs. 6-7", "Paper Fig. 4",
                   "scaling/scaling_return.png", "discharge/discharge_states.png",
                   "compare/compare.png", "| IPPO | 1 |", "reallocation time",
                   "adapt/recover_times.png", "| discharge | expert | 2 |"):  # fmt: skip
        assert needle in text, needle
    for link in (line.split("](")[1].rstrip(")") for line in text.splitlines() if "![" in line):
        assert (tmp_path / "rep" / link).is_file(), link
    report = run_reproduce(str(ckpt), budget, tmp_path / "rep2", compare_dir=tmp_path / "none")
    assert "Not included: no compare results" in report.read_text()
    # the report of rep2 redrawn with a comparison that ran on its own (the real module)
    rec = {"format": compare_module.FORMAT, "algo": "ippo", "complete": True, "evals": [
        {"env_steps": s, "return_per_agent": r, "demand_satisfied": d, "collisions": 0.0}
        for s, r, d in ((0, 0.1, 0.2), (64, 0.5, 0.375))]}  # fmt: skip
    (compare / "runs" / "ippo_s0.json").write_text(json.dumps(rec))
    text = report_command(str(tmp_path / "rep2"), compare_dir=str(compare)).read_text()
    assert "Not included: no compare results" not in text and "0.375 ± 0.000" in text
    assert read_json(tmp_path / "rep2" / "reproduce.json")["compare_dir"] == str(compare)
    with pytest.raises(ValueError, match="compare_dir"):
        report_command(str(tmp_path / "rep2"), compare_dir=str(tmp_path / "none"))


def test_labels_placed_next_to_crowded_points_do_not_overlap():
    from matplotlib.text import Text

    from lgtc.eval.plots import place_labels, plt

    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal(0.2, 0.03, (10, 2)), [[0.8, 0.8], [0.81, 0.8]]])
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.scatter(*xy.T)
    ax.set(xlim=(-1, 1), ylim=(-1, 1), aspect="equal")
    labels = place_labels(ax, xy, [f"{i}: {-0.1 * i:.3f}" for i in range(len(xy))])
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [Text.get_window_extent(t, r) for t in labels]
    assert all(not a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
    assert [t.xy for t in labels] == [tuple(p) for p in xy]  # each points at its own point
    plt.close(fig)
