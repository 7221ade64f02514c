"""Bit-identity of training across a refactoring: sha256 of the state after short runs.

Each case trains a few iterations of one kind of run (pure RL on the default recipe, guided by
the expert, mixed team sizes, MOMAPPO's vector critic, ...) on one torch thread and hashes the
parameters, the whole trainer state (``state_dict``: Adam moments, RNG states, environments,
recurrent team states) and the logged figures (timings left out). The ``resume-*`` cases load
a committed checkpoint of docs/results/checkpoints and train one more iteration from it, so a
change to the checkpoint layout or to resuming shows too.

Floats differ across CPUs and torch builds: record and check on the same machine.

    .venv/bin/python benchmarks/trainer_hashes.py --record /tmp/before.json   # old code
    .venv/bin/python benchmarks/trainer_hashes.py --check /tmp/before.json    # new code

Last printed line: one JSON object, case -> ``{"params", "state", "logs"}`` digests (with
``--check``: ``{"identical": bool, "differing": [...]}``); ``--check`` exits 1 on a difference.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHECKPOINTS = ROOT / "docs" / "results" / "checkpoints"
TIMINGS = {"steps_per_s", "collect_s", "update_s", "wall_s", "cpu_s"}


def digest(tensors: dict) -> str:
    import torch

    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].detach().contiguous().cpu()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def summary(tr, rows: list[dict]) -> dict[str, str]:
    params = {f"policy.{k}": v for k, v in tr.policy.state_dict().items()}
    params.update({f"value.{k}": v for k, v in tr.value.state_dict().items()})
    tensors, meta = tr.state_dict()
    logs = [{k: v for k, v in sorted(r.items()) if k not in TIMINGS} for r in rows]
    return {
        "params": digest(params),
        "state": digest(tensors) + ":" + hashlib.sha256(json.dumps(meta).encode()).hexdigest(),
        "logs": hashlib.sha256(json.dumps(logs).encode()).hexdigest(),
    }


def cases() -> dict:
    from lgtc.algos.config import RunConfig
    from lgtc.algos.presets import preset

    def small(name: str, **kw):
        cfg = preset(name)
        run = RunConfig(total_steps=3 * 256, num_envs=16, iteration_steps=256)
        ppo = replace(cfg.ppo, batch_size=8, epochs=2, **kw.pop("ppo", {}))
        return replace(cfg, run=run, ppo=ppo, progress=False, tensorboard=False, threads=1, **kw)

    mixed = ((5, 3), (14, 6))
    return {
        "default": small("default"),
        "guided": small("guided"),
        "guided-consumer": small("guided", ppo={"imitation_target": "consumer"}),
        "guided-action": small("guided", ppo={"imitation_target": "action"}),
        "guided-decay": small("guided", ppo={"imitation_steps": 300}),
        # recorded before mixed_update existed: the sizes in turns
        "mixed": small("default", mixed_sizes=mixed, mixed_update="turns"),
        "mixed-guided": small("guided", mixed_sizes=mixed, mixed_update="turns"),
        "momappo": small("default", algo="momappo", mixed_sizes=mixed[:1], mixed_update="turns"),
        "ippo-kl": small("default", algo="ippo", ppo={"target_kl": 1e-4, "anneal_lr": True}),
        "paper": replace(small("paper"), ppo=replace(small("paper").ppo, batch_size=16)),
    }


def run_case(cfg, n_iter: int) -> dict[str, str]:
    from lgtc.algos.runner import iterate, make_trainer

    tr = make_trainer(cfg)
    rows = [iterate(tr) for _ in range(n_iter)]
    return summary(tr, rows)


def resume_case(run_dir: Path) -> dict[str, str]:
    from lgtc.algos.runner import iterate, load_trainer

    tr, _ = load_trainer(
        run_dir / "checkpoints" / (run_dir / "checkpoints/latest").read_text().strip()
    )
    tr.cfg = replace(tr.cfg, threads=1)
    return summary(tr, [iterate(tr)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--record", type=Path, help="write the digests to this JSON file")
    g.add_argument("--check", type=Path, help="compare the digests with this JSON file")
    ap.add_argument("--iters", type=int, default=3, help="iterations per training case")
    ap.add_argument("--no-resume", action="store_true", help="skip the committed checkpoints")
    a = ap.parse_args()

    from lgtc.threads import set_threads

    set_threads(1)
    out: dict = {}
    for name, cfg in cases().items():
        t0, c0 = time.perf_counter(), time.process_time()
        out[name] = run_case(cfg, a.iters)
        print(f"{name}: {out[name]['params'][:16]} ({time.perf_counter() - t0:.1f} s wall, "
              f"{time.process_time() - c0:.1f} s CPU)", file=sys.stderr)  # fmt: skip
    if not a.no_resume:
        for d in ("lgtc-ippo-default-s2", "lgtc-ippo-guided-s2"):
            t0, c0 = time.perf_counter(), time.process_time()
            out[f"resume-{d}"] = resume_case(CHECKPOINTS / d)
            print(f"resume-{d}: {out[f'resume-{d}']['params'][:16]} "
                  f"({time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU)",
                  file=sys.stderr)  # fmt: skip
    if a.record is not None:
        a.record.write_text(json.dumps(out, indent=1))
    if a.check is not None:
        want = json.loads(a.check.read_text())
        diff = [f"{c}.{k}" for c in want if c in out for k in want[c] if want[c][k] != out[c][k]]
        print(json.dumps({"identical": not diff, "differing": diff}))
        sys.exit(1 if diff else 0)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
