"""The README: a user's page of at most 150 lines above its development section; its results
table's figures for the recommended recipe are those of the files it cites; every preset it
names exists; each comparison command is the one that produced its folder
(``docs/results/compare``, ``docs/results/compare_paper``), and the PettingZoo and TorchRL
snippets run as written."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()


COMPARE_LINES = [
    ln for ln in README.splitlines() if ln.startswith(".venv/bin/lgtc experiment compare")
]


def test_the_readme_names_both_comparisons():
    outs = {ln.split("--out ")[1].split()[0] if "--out " in ln else "-" for ln in COMPARE_LINES}
    assert outs == {"-", "docs/results/compare_paper"}


@pytest.mark.parametrize("line", COMPARE_LINES, ids=["default", "paper"])
def test_each_readme_compare_command_produced_its_folder(monkeypatch, line):
    from lgtc.cli import compare_args
    from lgtc.experiments.compare import record_header, same_settings

    argv = shlex.split(line.split("#", 1)[0])[3:]
    monkeypatch.chdir(ROOT)
    args, out = compare_args(argv)
    runs = sorted((ROOT / out / "runs").glob("*.json"))
    assert len(runs) == len(args.algos) * args.seeds == 20
    for path in runs:
        rec = json.loads(path.read_text())
        cfg = args.train_config(rec["algo"], rec["seed"], Path(out) / "train" / path.stem)
        assert same_settings(record_header(cfg, args), rec) == [], path.name
        assert rec["total_steps"] == args.run.total_steps and rec["complete"]


def test_the_users_part_is_short_and_names_only_the_presets_that_exist():
    from lgtc.algos.presets import PRESETS

    user = README.split("\n## Development\n")[0]
    assert "\n## Development\n" in README and len(user.splitlines()) <= 150
    named = set(re.findall(r"--(?:preset|recipe)[ =]([a-z-]+)", README))
    assert named and named <= set(PRESETS)
    assert "make demo" in user and "make test" in user


def _row(label: str) -> list[str]:
    line = next(ln for ln in README.splitlines() if ln.startswith(f"| {label}"))
    return [c.strip() for c in line.strip("|").split("|")]


def _span(xs: list[float], digits: int) -> str:
    lo, hi = f"{min(xs):.{digits}f}", f"{max(xs):.{digits}f}"
    return lo if lo == hi else f"{lo}-{hi}"


def test_the_recommended_rows_figures_are_those_of_its_files():
    """The ``default`` row: the default task (demand over the expert's) and the collisions
    from each seed's ``default_task.json``, the suite's worst seed per scenario from each
    ``summary.json``, the sizes from ``mixed_sizes``, the CPU-minutes from the solo run."""
    import csv

    res = ROOT / "docs" / "results"
    runs = [f"n1-sizes-s{s}" for s in range(3)]
    task = [json.loads((res / "adapt_recipe" / r / "default_task.json").read_text()) for r in runs]
    ratio = [t["ippo"]["demand_satisfied"] / t["expert"]["demand_satisfied"] for t in task]
    coll = [t["ippo"]["collisions"] for t in task]
    scen = ("drain", "loss", "loss2", "join", "demand", "discharge")
    suite = [json.loads((res / "adapt_recipe" / r / "summary.json").read_text()) for r in runs]
    worst = [min(s["scenarios"][k][r]["recover_rate"] for s, r in zip(suite, runs)) for k in scen]

    def size(name: str) -> str:
        d = [json.loads((res / "mixed_sizes" / r / f"{name}.json").read_text()) for r in runs]
        return _span(
            [x["ippo"]["demand_satisfied"] / x["expert"]["demand_satisfied"] for x in d], 2
        )

    with (res / "adapt_recipe" / "gs-alone-s0" / "progress.csv").open() as f:
        cpu_min = float(list(csv.DictReader(f))[-1]["cpu_s"]) / 60
    row = _row("**`default`**")
    assert row[1] == _span(ratio, 3)
    assert row[2] == " / ".join(f"{w:.2f}" for w in worst)
    assert row[3] == " / ".join(size(n) for n in ("n40", "n80", "m10"))
    assert row[4] == f"{round(min(coll))}-{round(max(coll))}"
    assert row[5] == f"{cpu_min:.1f}"


def test_the_other_rows_figures_are_those_of_their_files():
    """The paper's network (the guided LGTC-IPPO), the expert and the heuristic: the default
    task, collisions and CPU-minutes from ``learning.json``, the suite from ``adapt.json``,
    the sizes from ``mixed_sizes/guided-s2``."""
    res = ROOT / "docs" / "results"
    learn = json.loads((res / "learning.json").read_text())
    adapt = json.loads((res / "adapt.json").read_text())["scenarios"]
    scen = ("drain", "loss", "loss2", "join", "demand", "discharge")
    sizes = {n: json.loads((res / "mixed_sizes" / "guided-s2" / f"{n}.json").read_text())
             for n in ("n40", "n80", "m10")}  # fmt: skip

    def over(method: str) -> str:
        return " / ".join(
            f"{d[method]['demand_satisfied'] / d['expert']['demand_satisfied']:.2f}"
            for d in sizes.values()
        )

    def suite(method: str) -> str:
        return " / ".join(f"{adapt[k][method]['recover_rate']:.2f}" for k in scen)

    lgtc = _row("the paper's LGTC-IPPO")
    assert lgtc[1:] == [
        f"{learn['guided_over_expert']:.3f}", suite("lgtc-ippo-guided-s2"), over("lgtc-ippo"),
        f"{learn['guided_collisions_per_episode']:.1f}", f"{learn['guided_train_cpu_minutes']:.1f}",
    ]  # fmt: skip
    expert = _row("centralized expert")
    assert expert[1] == f"1 ({learn['expert_demand_satisfied']:.3f})"
    assert {adapt[k]["expert"]["recover_rate"] for k in scen} == {1.0}
    assert expert[4] == f"{learn['expert_collisions_per_episode']:.0f}"
    heur = _row("greedy heuristic")
    assert heur[1:5] == [
        f"{learn['heuristic_over_expert']:.3f}", suite("heuristic"), over("heuristic"),
        f"{learn['heuristic_collisions_per_episode']:.0f}",
    ]  # fmt: skip


def _snippet(marker: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    return next(b for b in blocks if marker in b)


def test_the_readme_pettingzoo_snippet_runs():
    pytest.importorskip("pettingzoo", reason="needs the lgtc[pettingzoo] extra")
    ns: dict = {}
    exec(_snippet("lgtc.env.pettingzoo"), ns)
    team, env = ns["team"], ns["env"]
    assert team.S.shape == (1, env.cfg.n_agents, env.cfg.n_agents)


def test_the_readme_torchrl_snippet_runs():
    pytest.importorskip("torchrl", reason="needs the lgtc[torchrl] extra")
    ns: dict = {}
    exec(_snippet("lgtc.env.torchrl"), ns)
    assert ns["td"]["next", "agents", "reward"].shape == (8, 10, 10, 1)


def test_the_auction_rows_figures_are_those_of_its_files():
    """The consensus auction: the default task (over the expert on the same 50 episodes) and
    its collisions from ``recommended/default_task_s100000_cbf.json``, the suite from
    ``auction.json``'s ``adapt``, the sizes from ``recommended/sizes``."""
    res = ROOT / "docs" / "results"
    task = json.loads((res / "recommended" / "default_task_s100000_cbf.json").read_text())
    adapt = json.loads((res / "auction.json").read_text())["adapt"]
    scen = ("drain", "loss", "loss2", "join", "demand", "discharge")
    sizes = [json.loads((res / "recommended" / "sizes" / f"{n}.json").read_text())
             for n in ("n40", "n80", "m10")]  # fmt: skip
    row = _row("consensus auction")
    assert (
        row[1] == f"{task['auction']['demand_satisfied'] / task['expert']['demand_satisfied']:.3f}"
    )
    assert row[2] == " / ".join(f"{adapt[k]['auction']['recover_rate']:.2f}" for k in scen)
    assert row[3] == " / ".join(
        f"{d['auction']['demand_satisfied'] / d['expert']['demand_satisfied']:.2f}" for d in sizes
    )
    assert row[4] == f"{task['auction']['collisions']:.0f}"
