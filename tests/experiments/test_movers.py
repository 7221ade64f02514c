"""``lgtc experiment adapt-movers`` on a hand-made recording: the mover, its cluster change and
when its state moves against when it leaves (the paper's Fig. 7 question over many events)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lgtc.experiments import adapt_movers as movers


def _recording(state_switch: int) -> dict:
    """T = 10, one episode, N = 4, M = 2. Agents 0, 1, 2 sit at consumer 0 and agent 3 at
    consumer 1; at step 3 agent 3 is lost, leaving consumer 1 uncovered; agent 1 leaves
    consumer 0 at step 4 and reaches consumer 1 at step 6. Agent 1's state turns from (1, 0) to
    (0, 1) at ``state_switch``; the others' states never change."""
    T, N, M = 10, 4, 2
    at = np.zeros((T, 1, N, M), dtype=bool)
    at[:, 0, [0, 2], 0] = True
    at[:4, 0, 1, 0] = True
    at[6:, 0, 1, 1] = True
    at[:3, 0, 3, 1] = True
    active = np.ones((T, 1, N), dtype=bool)
    active[3:, 0, 3] = False
    cov = at.any(2)  # [T, 1, M]
    lost = ~cov  # both consumers always need an agent
    x = np.zeros((T, 1, N, 2))
    x[:, 0, [0, 2]] = (1.0, 0.0)
    x[:, 0, 3] = (0.0, 1.0)
    x[:, 0, 1] = (1.0, 0.0)
    x[state_switch:, 0, 1] = (0.0, 1.0)
    return {"x": x, "at": at, "lost": lost, "cov": cov, "active": active}


def test_mover_changes_cluster_after_leaving():
    f = movers.event_figures(_recording(state_switch=5), 0, 3, hold=1, dt=0.05)
    assert f is not None and f["from"] == "consumer"
    assert f["mover_state_change"] == pytest.approx(1.0)
    assert f["stayer_state_change"] == pytest.approx(0.0)
    assert f["mover_changes_most"] is True
    assert f["mover_kept_state_mates"] == 0.0  # with {0, 2} before, alone after
    assert f["stayer_kept_state_mates"] == pytest.approx(0.5)  # lost the mover, kept the other
    assert f["mover_kept_group_mates"] == 0.0
    assert f["ari_after"] == pytest.approx(1.0)
    assert f["state_leads_leaving_s"] == pytest.approx(-0.05)  # left at 4, state moved at 5


def test_state_that_moves_first_leads():
    f = movers.event_figures(_recording(state_switch=3), 0, 3, hold=1, dt=0.05)
    assert f["state_leads_leaving_s"] == pytest.approx(0.05)
    s = movers.summarize([f])
    assert s["movers_from_a_consumer"] == 1
    assert s["mover_changes_state_cluster_rate"] == 1.0
    assert s["stayer_changes_state_cluster_rate"] == 0.0


def test_no_re_cover_gives_no_figures():
    rec = _recording(state_switch=5)
    rec["cov"][4:, 0, 1] = False  # nobody ever reaches consumer 1
    assert movers.event_figures(rec, 0, 3, hold=1, dt=0.05) is None


def test_the_command_runs_a_checkpoint_on_the_suite_and_writes_every_event(
    tmp_path, tiny_config, capsys
):
    from lgtc.algos.runner import train
    from lgtc.cli import main
    from lgtc.env import EnvConfig

    env = EnvConfig(n_agents=4, n_consumers=2, n_kinds=2, max_steps=12, kinds_per_consumer=1)
    train(tiny_config(tmp_path / "run", total=64, env=env))
    out = tmp_path / "movers.json"
    main(["experiment", "adapt-movers", "loss", str(tmp_path / "run"), "--episodes", "4",
          "--net", "value", "--out", str(out)])  # fmt: skip
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    res = json.loads(out.read_text())
    assert printed == {k: res[k] for k in ("scenario", "checkpoint", "net", "summary")}
    assert (res["scenario"], res["net"]) == ("loss", "value")
    assert res["summary"] == movers.summarize(res["events"])
    assert res["summary"]["recovered_events"] == len(res["events"]) <= 4
    with pytest.raises(SystemExit) as e:  # not a scenario of the suite
        main(["experiment", "adapt-movers", "nope", str(tmp_path / "run")])
    assert e.value.code == 2
