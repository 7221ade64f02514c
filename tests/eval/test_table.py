"""``lgtc eval``'s table keeps its columns apart whatever the figures' widths (large teams
collide hundreds of thousands of pair-steps per episode)."""

from __future__ import annotations

from lgtc.eval.commands import _print_table


def test_columns_stay_apart_with_wide_figures(capsys):
    row = {"return_per_agent": -12.07, "return_per_agent_std": 8.914, "demand_satisfied": 0.527,
           "demand_satisfied_std": 0.028, "collisions": 177860.0}  # fmt: skip
    _print_table({"lgtc-ippo": row})
    head, line = capsys.readouterr().out.splitlines()
    assert line.split() == [
        "lgtc-ippo",
        "-12.070",
        "±",
        "8.914",
        "0.527",
        "±",
        "0.028",
        "177860.00",
    ]
    assert len(line) == len(head)  # aligned under the header
