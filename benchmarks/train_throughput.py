"""Training throughput: environment steps per CPU-second of full training iterations
(collect + update), the paper's Table I configuration against the default recipe, side by side.

Both configurations train LGTC-IPPO on the default task (N = 10, M = 4) on one torch thread.
After ``--warmup`` iterations each, they alternate, one iteration at a time, for ``--iters``
iterations each (so a load change on the machine hits both); the CPU time of this process
(``time.process_time``) is what is counted, so other processes on the machine change the
figures less than wall time would. Presets: ``lgtc.algos.presets``.

    .venv/bin/python benchmarks/train_throughput.py [--iters 4] [--warmup 1]

Last printed line: one JSON object with ``steps_per_cpu_s_table1``, ``steps_per_cpu_s_default``
and ``speedup_vs_table1`` (their ratio), plus the collect / update split of each.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=4, help="timed iterations per configuration")
    ap.add_argument("--warmup", type=int, default=1, help="untimed iterations per configuration")
    a = ap.parse_args()

    from lgtc.algos.config import TrainConfig
    from lgtc.algos.presets import preset
    from lgtc.algos.runner import make_trainer
    from lgtc.threads import set_threads

    set_threads(1)
    trainers = {}
    for name, key in (("table1", "paper"), ("default", "default")):
        cfg = preset(key) if key == "paper" else TrainConfig()  # "default": pure RL
        cfg = replace(cfg, progress=False, tensorboard=False, threads=1)
        trainers[name] = make_trainer(cfg)
    for tr in trainers.values():
        for _ in range(a.warmup):
            tr.update(tr.collect())
    cpu = {n: {"collect": 0.0, "update": 0.0, "steps": 0} for n in trainers}
    for _ in range(a.iters):
        for name, tr in trainers.items():
            c0 = time.process_time()
            data = tr.collect()
            c1 = time.process_time()
            tr.update(data)
            c2 = time.process_time()
            cpu[name]["collect"] += c1 - c0
            cpu[name]["update"] += c2 - c1
            cpu[name]["steps"] += tr.cfg.run.iteration_steps
    out: dict = {}
    for name, c in cpu.items():
        total = c["collect"] + c["update"]
        out[f"steps_per_cpu_s_{name}"] = c["steps"] / total
        out[f"collect_cpu_s_per_iter_{name}"] = c["collect"] / a.iters
        out[f"update_cpu_s_per_iter_{name}"] = c["update"] / a.iters
        print(
            f"{name:8s} {out[f'steps_per_cpu_s_{name}']:8.0f} env steps / CPU-s  "
            f"(collect {c['collect'] / a.iters:.2f} s, update {c['update'] / a.iters:.2f} s "
            f"per {trainers[name].cfg.run.iteration_steps}-step iteration)"
        )
    out["speedup_vs_table1"] = out["steps_per_cpu_s_default"] / out["steps_per_cpu_s_table1"]
    out["iters"] = a.iters
    out["torch_threads"] = 1
    print(json.dumps(out))


if __name__ == "__main__":
    main()
