"""``lgtc sweep``: Ray Tune over any training config fields (the ``lgtc[ray]`` extra).

    lgtc sweep --grid ppo.lr=1e-4,3e-4,1e-3 --seeds 3 --run.total-steps 200000
    lgtc sweep --random ppo.lr=loguniform:1e-4:1e-2 --random model.feat-dim=choice:16,32 \\
        --samples 8 --seeds 2

Each trial is one training run (the flags not of the sweep are ``lgtc train``'s, shared by
every trial; ``--grid FIELD=V1,V2,..`` tries every value, ``--random FIELD=uniform:LO:HI |
loguniform:LO:HI | choice:V1,V2,..`` draws ``--samples`` values, seeded by
``--search-seed``; grids, draws and seeds are crossed). After training, a trial's
deterministic policy is evaluated on ``--eval-episodes`` fixed-seed episodes (the same for
every trial) and reports its final demand satisfied. The ``train`` flags are parsed once, into
the base config; a trial's values are dotted fields (``ppo.lr``) set on it with
``lgtc.configio.override`` (``dataclasses.replace``), so every trial's config is validated as
``lgtc train`` would. Layout of ``--out``::

    trials/<trial>/   each trial's run directory
    tune/             Ray Tune's experiment state
    sweep.json        every trial: its values, seed, metrics (or error)
    sweep.md          the trials, then the mean ± std over seeds of each setting
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from lgtc.algos import TrainConfig, load_train_config
from lgtc.checkpoint import atomic_write_text
from lgtc.configio import override, to_dict
from lgtc.experiments.common import mean_std

METRIC = "demand_satisfied"
DISTRIBUTIONS = ("uniform", "loguniform", "choice")


def _parse_assign(text: str, what: str) -> tuple[str, str]:
    if "=" not in text or not text.split("=", 1)[1]:
        raise ValueError(f"{what} {text!r} is invalid: accepted values are FIELD=VALUES")
    field, values = text.split("=", 1)
    return field.lstrip("-"), values


def search_space(grid: list[str], random: list[str]) -> dict[str, Any]:
    """Tune's ``param_space`` of ``--grid`` / ``--random``: one key per field (its flag name),
    values kept as strings (``override`` parses them as the field's type)."""
    from ray import tune

    space: dict[str, Any] = {}
    for g in grid:
        field, values = _parse_assign(g, "--grid")
        space[field] = tune.grid_search(values.split(","))
    for r in random:
        field, spec = _parse_assign(r, "--random")
        dist, _, rest = spec.partition(":")
        if dist not in DISTRIBUTIONS or not rest:
            raise ValueError(
                f"--random {r!r} is invalid: accepted values are FIELD=uniform:LO:HI, "
                "FIELD=loguniform:LO:HI or FIELD=choice:V1,V2,.."
            )
        if dist == "choice":
            space[field] = tune.choice(rest.split(","))
        else:
            lo, _, hi = rest.partition(":")
            try:
                a, b = float(lo), float(hi)
            except ValueError:
                raise ValueError(f"--random {r!r}: LO and HI must be numbers") from None
            if not (a < b and (dist == "uniform" or a > 0)):
                raise ValueError(f"--random {r!r}: needs LO < HI (and LO > 0 for loguniform)")
            space[field] = (tune.uniform if dist == "uniform" else tune.loguniform)(a, b)
    return space


def trial_config(base: TrainConfig, values: dict[str, Any]) -> TrainConfig:
    """The trial's ``TrainConfig``: ``base`` with the trial's values (``{dotted field:
    value}``, strings parsed as the field's type; ``seed`` and ``run_dir`` too), each set with
    ``override`` so that every config validates it."""
    for path, v in values.items():
        base = override(base, path, v)
    return base


def _trial(config: dict[str, Any]) -> None:
    """A Tune trial: train, evaluate, report (``config``: the sweep's fixed settings under
    ``"_sweep"`` and the trial's values)."""
    from ray import tune

    from lgtc.algos.runner import train
    from lgtc.eval.policy import evaluator

    fixed = config["_sweep"]
    values = {k: v for k, v in config.items() if k != "_sweep"}
    run_dir = Path(fixed["out"]) / "trials" / tune.get_context().get_trial_name()
    base = load_train_config(fixed["base"])
    cfg = trial_config(base, {**values, "run_dir": str(run_dir)})
    tr = train(cfg, overwrite=True)
    metrics = evaluator(fixed["eval_episodes"], fixed["eval_seed"])(tr)
    tune.report({**metrics, "env_steps": tr.env_steps})


def sweep_table(trials: list[dict]) -> str:
    """Markdown: every trial, then the mean ± std over seeds of each setting."""
    fields = sorted({k for t in trials for k in t["values"]} - {"seed"})
    head = "| " + " | ".join([*fields, "seed", "demand satisfied", "return / agent"]) + " |"
    rows = [head, "|" + "---|" * (len(fields) + 3)]
    groups: dict[tuple, list[float]] = {}
    for t in trials:
        cells = [str(t["values"].get(f, "")) for f in fields] + [str(t["values"].get("seed"))]
        if t.get("error"):
            cells += [f"error: {t['error']}", ""]
        else:
            m = t["metrics"]
            cells += [f"{m[METRIC]:.3f} ± {m[METRIC + '_std']:.3f}",
                      f"{m['return_per_agent']:.3f}"]  # fmt: skip
            key = tuple(t["values"].get(f) for f in fields)
            groups.setdefault(key, []).append(m[METRIC])
        rows.append("| " + " | ".join(cells) + " |")
    rows += ["", "| " + " | ".join([*fields, "seeds", "demand satisfied (mean ± std over seeds)"])
             + " |", "|" + "---|" * (len(fields) + 2)]  # fmt: skip
    for key, xs in sorted(groups.items(), key=lambda kv: -mean_std(kv[1])[0]):
        m, sd = mean_std(xs)
        rows.append("| " + " | ".join([*map(str, key), str(len(xs)), f"{m:.3f} ± {sd:.3f}"]) + " |")
    return "\n".join(rows) + "\n"


def sweep_parser() -> argparse.ArgumentParser:
    """The flags of ``lgtc sweep`` itself (the others are ``lgtc train``'s)."""
    p = argparse.ArgumentParser(
        prog="lgtc sweep",
        description=__doc__.split("\n\n")[0] + " Flags not listed here are `lgtc train` flags "
        "shared by every trial (e.g. --run.total-steps 200000, sac --algo vdn-sac; --preset "
        "NAME first).",
    )
    add = p.add_argument
    add(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2,..",
        help="try every value of a config field, a dotted path such as ppo.lr (repeatable)",
    )
    add(
        "--random",
        action="append",
        default=[],
        metavar="FIELD=DIST",
        help="draw a field: uniform:LO:HI, loguniform:LO:HI or choice:V1,V2,..",
    )
    add("--samples", type=int, default=1, help="draws of the --random fields")
    add("--search-seed", type=int, default=0, help="seed of the draws")
    add("--seeds", type=int, default=1, help="training seeds per setting")
    add("--first-seed", type=int, default=0)
    add(
        "--eval-episodes",
        type=int,
        default=20,
        help="fixed-seed episodes of each trial's final evaluation",
    )
    add("--eval-seed", type=int, default=100_000)
    add(
        "--out",
        default=time.strftime("sweeps/%Y%m%d-%H%M%S"),
        help="output folder (default sweeps/<time>)",
    )
    add(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="a cluster's address (ray start --head); default: a local Ray",
    )
    add("--workers", type=int, default=1, help="trials at once on a local Ray")  # fmt: skip
    return p


def run_sweep(base: TrainConfig, args: argparse.Namespace) -> list[dict]:
    """Run the sweep (see the module docstring); returns the trials of ``sweep.json``."""
    from lgtc.eval.distributed import require_ray, start_ray, stop_ray

    require_ray()
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    grid, random, out, seeds, samples = args.grid, args.random, args.out, args.seeds, args.samples
    eval_episodes, eval_seed, workers = args.eval_episodes, args.eval_seed, args.workers
    for name, v, lo in (("--seeds", seeds, 1), ("--samples", samples, 1),
                        ("--eval-episodes", eval_episodes, 1), ("--workers", workers, 1)):  # fmt: skip
        if v < lo:
            raise ValueError(f"{name}={v} is invalid: accepted values are integers >= {lo}")
    space = search_space(grid, random)
    if not space:
        raise ValueError("nothing to sweep: give --grid FIELD=V1,V2,.. or --random FIELD=DIST")
    root = Path(out).resolve()
    first = {k: v["grid_search"][0] for k, v in space.items() if isinstance(v, dict)}
    trial_config(base, first)  # a grid point, checked now
    fixed = {
        "base": to_dict(base), "out": str(root),
        "eval_episodes": eval_episodes, "eval_seed": eval_seed,
    }  # fmt: skip
    space["seed"] = tune.grid_search(list(range(args.first_seed, args.first_seed + seeds)))
    space["_sweep"] = fixed
    started = start_ray(args.ray, num_cpus=workers)
    t0 = time.perf_counter()
    try:
        tuner = tune.Tuner(
            tune.with_resources(_trial, {"cpu": max(base.threads, 1)}),
            param_space=space,
            tune_config=tune.TuneConfig(
                num_samples=samples,
                search_alg=BasicVariantGenerator(random_state=args.search_seed),
                max_concurrent_trials=workers,
            ),
            run_config=tune.RunConfig(name="tune", storage_path=str(root), verbose=0),
        )
        results = tuner.fit()
    finally:
        stop_ray(started)
    trials = []
    for r in results:
        values = {k: v for k, v in r.config.items() if k != "_sweep"}
        t: dict[str, Any] = {"values": values}
        if r.error is not None:
            t["error"] = " ".join(str(r.error).split())[-300:]
        else:
            t["metrics"] = {k: r.metrics[k] for k in r.metrics if k.startswith(
                ("demand_satisfied", "return_per_agent", "collisions", "env_steps"))}  # fmt: skip
        trials.append(t)
    trials.sort(key=lambda t: json.dumps(t["values"], sort_keys=True))
    record = {"format": "lgtc-sweep-v2", "base": to_dict(base), "grid": grid,
              "random": random, "seeds": seeds, "samples": samples,
              "eval_episodes": eval_episodes, "eval_seed": eval_seed,
              "wall_s": time.perf_counter() - t0, "trials": trials}  # fmt: skip
    atomic_write_text(root / "sweep.json", json.dumps(record, indent=1))
    atomic_write_text(root / "sweep.md", sweep_table(trials))
    return trials
