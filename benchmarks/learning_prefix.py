"""Does the code still give what ``benchmarks/learning.py`` recorded? Reruns the first
``--evals`` evaluations of one recorded run (``docs/results/learning_runs/runs/METHOD_sSEED.json``)
with the benchmark's own job and prints, per evaluation, the figures beside the record.

    .venv/bin/python benchmarks/learning_prefix.py --method guided --evals 2 [--tree DIR]

``--tree`` runs another checkout's code (e.g. ``git archive REV | tar -x -C DIR``) instead of
this one, so that two versions can be compared on the same machine: equal there means the
change did not move training. Against the record, equality holds only on the machine that
made it (torch's kernels round differently on another instruction set, and training carries
that forward). The last line is a JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).parents[1]
KEYS = ("demand_satisfied", "return_per_agent", "collisions")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--method", default="lgtc-ippo", help="lgtc-ippo, guided, ippo or paper")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--evals", type=int, default=2, help="trained evaluations to rerun (>= 1)")
    ap.add_argument("--tree", default=str(ROOT), help="the checkout whose code runs")
    a = ap.parse_args()
    if a.evals < 1:
        sys.exit(f"--evals={a.evals} is invalid: accepted values are integers >= 1")
    tree = Path(a.tree)
    sys.path[:0] = [str(tree / "src"), str(tree / "benchmarks")]
    import learning  # the benchmark of that checkout

    rec_path = ROOT / "docs/results/learning_runs/runs" / f"{a.method}_s{a.seed}.json"
    rec = json.loads(rec_path.read_text())
    out = Path(tempfile.mkdtemp(prefix="lgtc-learning-prefix-"))
    ns = argparse.Namespace(
        eval_every=rec["eval_every"], episodes=rec["eval_episodes"], eval_seed=rec["eval_seed"],
        out=str(out),
    )  # fmt: skip
    t, c = time.perf_counter(), time.process_time()
    learning._job(a.method, a.seed, a.evals * rec["eval_every"], ns)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    got = json.loads((out / "runs" / f"{a.method}_s{a.seed}.json").read_text())["evals"]
    rows = []
    for g, r in zip(got, rec["evals"]):
        rows.append({"env_steps": g["env_steps"], **{k: [g[k], r[k]] for k in KEYS}})
        same = all(g[k] == r[k] for k in KEYS)
        figs = "  ".join(f"{k} {g[k]:.6g} (recorded {r[k]:.6g})" for k in KEYS)
        print(f"{g['env_steps']:>8}  {figs}  {'equal' if same else 'differs'}")
    print(json.dumps({"method": a.method, "seed": a.seed, "tree": str(tree), "evals": rows,
                      "wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}))  # fmt: skip


if __name__ == "__main__":
    main()
