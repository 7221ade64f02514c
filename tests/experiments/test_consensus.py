"""``lgtc experiment consensus``: the probe of how far a change of agent 0's input travels along
a chain of agents, on a tiny trained checkpoint."""

from __future__ import annotations

import json

import pytest

from lgtc.algos.runner import train
from lgtc.cli import main
from lgtc.experiments.consensus import CHAIN


def test_the_probe_reports_each_hop_and_writes_its_file(tmp_path, tiny_config, capsys):
    train(tiny_config(tmp_path / "run", total=64))
    out = tmp_path / "consensus.json"
    main(["experiment", "consensus", str(tmp_path / "run"), "--scenes", "3", "--ticks", "4",
          "--out", str(out)])  # fmt: skip
    res = json.loads(out.read_text())
    assert (res["scenes"], res["ticks"], list(res["runs"])) == (3, 4, ["run"])
    for kind in ("supply", "demand"):
        r = res["runs"]["run"][kind]
        assert len(r["state_changed_share_per_hop"]) == CHAIN
        assert all(0.0 <= s <= 1.0 for s in r["state_changed_share_per_hop"])
        assert all(v >= 0.0 for v in r["state_change_mean_per_hop"])
        assert r["has_state"] is True and 0.0 <= r["gate_flipped_share"] <= 1.0
    # the demand agent 0's selected consumer shows enters agent 0's state
    assert res["runs"]["run"]["demand"]["state_changed_share_per_hop"][0] > 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith(f"wrote {out}")
    with pytest.raises(SystemExit) as e:
        main(["experiment", "consensus", str(tmp_path / "run"), "--ticks", "0"])
    assert e.value.code == 2
