"""The README's commands and snippets: each comparison command is the one that produced its
folder (``docs/results/compare``, ``docs/results/compare_paper``), and the PettingZoo and
TorchRL snippets run as written."""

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
