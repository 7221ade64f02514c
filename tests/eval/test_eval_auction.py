"""``lgtc eval``'s rows: the consensus auction beside the expert and the heuristic, and with
``--cbf`` every method, the learned policy included, also through the decentralized CBF
filter."""

from __future__ import annotations

from lgtc.eval.commands import eval_command

CKPT = "docs/results/checkpoints/lgtc-ippo-guided-s2"


def test_eval_has_the_auction_and_a_filtered_row_for_every_method(capsys):
    res = eval_command(CKPT, episodes=2, batch_size=2, cbf=True)
    names = {"lgtc-ippo", "expert", "heuristic", "auction"}
    assert set(res) == names | {f"{n}+cbf" for n in names}
    for n in names:  # the filter: no pair closer than collision_eps (the start is apart)
        assert res[f"{n}+cbf"]["collisions"] == 0
        assert 0 < res[n]["demand_satisfied"] <= 1
    assert res["auction"]["demand_satisfied"] > 0.5  # it coordinates: well above nothing
    out = capsys.readouterr().out
    assert "auction+cbf" in out and "lgtc-ippo+cbf" in out
