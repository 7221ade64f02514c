"""The package's layering: assign -> env -> models / control -> algos -> eval -> deploy ->
experiments -> cli. No module
imports a room above its own (lazy imports inside functions included)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).parents[1] / "src" / "lgtc"
#: Rooms each room may import (besides itself and the shared top-level modules).
ALLOWED = {
    "assign": set(),
    "env": {"assign"},
    "models": {"assign", "env"},
    "control": {"assign", "env"},
    "algos": {"assign", "env", "models", "control"},
    "eval": {"assign", "env", "models", "control", "algos"},
    "deploy": {"assign", "env", "models", "control", "algos", "eval"},
    # what studies a policy sits above what runs it (the generic loop in eval, the runtime)
    "experiments": {"assign", "env", "models", "control", "algos", "eval", "deploy"},
}
SHARED = {"validation", "checkpoint", "configio", "threads"}  # leaf modules any room may use


def imports(path: Path) -> set[str]:
    """The ``lgtc.<room>`` names a module imports, at any depth of its code."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        out |= {n.split(".")[1] for n in names if n.startswith("lgtc.") and n.count(".") >= 1}
    return out


def test_no_room_imports_a_room_above_it():
    bad = []
    for room, allowed in ALLOWED.items():
        for path in (SRC / room).rglob("*.py"):
            up = imports(path) - allowed - SHARED - {room}
            bad += [f"{path.relative_to(SRC)} imports lgtc.{r}" for r in sorted(up)]
    assert bad == []


def test_shared_modules_import_no_room():
    for name in SHARED:
        assert imports(SRC / f"{name}.py") == set(), name
