"""The ``lgtc`` command line (tyro): ``lgtc {train,eval,render,expert,demo,reproduce,export,
sweep} --help``, ``lgtc experiment {compare,scaling,clustering,discharge,report,replot} --help``
and ``lgtc deploy sim --help``.

A user error (a bad flag value, a missing or corrupt run directory, N < M, a run directory
that already holds a run) prints one line, ``lgtc: error: ...``, and exits with status 2;
``--debug`` (anywhere on the line) shows the traceback instead.
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Annotated

import tyro

from lgtc.algos.config import TrainConfig
from lgtc.algos.registry import ALGOS, TRAINER_NAMES

#: Flags ``train --resume`` accepts besides itself (a resumed run keeps its own config).
_RESUME_FLAGS = ("--resume", "--extend-to", "--extend_to", "--eval-episodes", "--eval_episodes")
#: Seed of the evaluation episodes of ``lgtc train`` (the same at every checkpoint).
TRAIN_EVAL_SEED = 10_000


def make_train_command(default: TrainConfig):
    """The ``train`` subcommand with ``default`` as the config every flag overrides."""

    def train_command(
        cfg: Annotated[TrainConfig, tyro.conf.arg(name="")] = default,
        resume: str | None = None,
        extend_to: int | None = None,
        overwrite: bool = False,
        eval_episodes: int = 10,
    ) -> None:
        """Train any method (lgtc-ippo, ippo, momappo, vdn-sac, qmix-sac). Every config field is
        a flag (``--env.n-agents``, ``--run.total-steps``, ``--model.unfolds``...); the flags of
        ``--ppo.*`` are for the PPO methods and ``--sac.*`` for the SAC ones. ``--preset NAME``
        (first) starts from a named recipe instead of the default: ``paper`` is the paper's
        network with Table I's settings (``lgtc.algos.presets``).

        ``--resume RUN_DIR`` continues a run from its latest checkpoint with the run's own config
        (any other flag is then an error), bit for bit; ``--extend-to STEPS`` with it first raises
        the run's ``total_steps`` to STEPS, to extend a finished run. A run directory that
        already holds a run is refused unless ``--overwrite`` (which replaces it).

        At every checkpoint the deterministic policy is evaluated on ``--eval-episodes``
        fixed-seed episodes (0: none); the metrics are logged (``eval/*``) and their demand
        satisfied ranks ``checkpoints/best``."""
        from lgtc.algos.runner import train
        from lgtc.eval.policy import evaluator

        if eval_episodes < 0:
            raise ValueError(f"eval_episodes={eval_episodes} is invalid: accepted values are >= 0")
        ev = evaluator(eval_episodes, TRAIN_EVAL_SEED) if eval_episodes else None
        tr = train(
            None if resume else cfg, resume=resume, extend_to=extend_to, overwrite=overwrite,
            evaluate=ev,
        )  # fmt: skip
        where = resume or cfg.run_dir
        print(f"done: {tr.iteration} iterations, {tr.env_steps} env steps; run in {where}")

    return train_command


train_command = make_train_command(TrainConfig())


def pop_preset(args: list[str]) -> tuple[TrainConfig, list[str]]:
    """``--preset NAME`` (or ``--preset=NAME``) taken out of ``train``'s arguments: the preset's
    config and the remaining arguments. Without it, the default config."""
    from lgtc.algos.presets import PRESETS, preset

    rest, name, i = [], "default", 0
    while i < len(args):
        a = args[i]
        if a == "--preset":
            if i + 1 >= len(args):
                raise UserError(f"--preset needs one of {tuple(PRESETS)}")
            name, i = args[i + 1], i + 2
            continue
        if a.startswith("--preset="):
            name = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    try:
        return preset(name), rest
    except ValueError as e:
        raise UserError(str(e)) from None


def _flag_names(args: list[str]) -> list[str]:
    return [a.split("=", 1)[0] for a in args if a.startswith("--")]


def check_train_flags(args: list[str]) -> str | None:
    """Why ``lgtc train ARGS`` must be refused before it runs, or None: a flag given with
    ``--resume`` (the run keeps its own config), ``--extend-to`` without ``--resume``, or a
    flag of the config section that the chosen method does not read (``--ppo.lr`` on a SAC
    run would be silently ignored)."""
    flags = _flag_names(args)
    if "--help" in flags or "-h" in args:
        return None
    if "--resume" in flags:
        if "--overwrite" in flags:
            return "--overwrite starts a new run: it cannot be given with --resume"
        other = [f for f in flags if f not in _RESUME_FLAGS]
        if other:
            return (
                f"{other[0]} cannot be given with --resume: a resumed run keeps its own config "
                "(only --extend-to STEPS may be added)"
            )
        return None
    if any(f in ("--extend-to", "--extend_to") for f in flags):
        return "--extend-to extends a finished run: give it with --resume RUN_DIR"
    algo = TrainConfig.algo  # the default
    for i, a in enumerate(args):
        if a.startswith("--algo="):
            algo = a.split("=", 1)[1]
        elif a == "--algo" and i + 1 < len(args):
            algo = args[i + 1]
    if algo not in ALGOS:
        return None  # tyro / TrainConfig report the bad value
    used = ALGOS[algo].trainer
    for f in flags:
        section = f[2:].split(".", 1)[0]
        if "." in f and section in TRAINER_NAMES and section != used:
            return (
                f"{f} is a setting of the {section} methods; algo {algo} trains with {used} "
                f"(its settings are --{used}.*)"
            )
    return None


def optional_value(args: list[str], flag: str, default: str) -> list[str]:
    """``flag`` given without a value (last, or before another flag) gets ``default``:
    ``--ray`` alone means ``--ray local``."""
    out = []
    for i, a in enumerate(args):
        out.append(a)
        if a == flag and (i + 1 == len(args) or args[i + 1].startswith("--")):
            out.append(default)
    return out


def compare_with_preset(args: list[str]):
    """``experiment compare`` with ``--preset NAME`` taken out of ``args``: the command whose
    env, model, run, ppo and sac sections default to the preset's (then any flag overrides)."""
    from dataclasses import replace

    from lgtc.experiments.compare import CompareArgs, make_compare_command

    base, rest = pop_preset(args)
    sections = {k: getattr(base, k) for k in ("env", "model", "run", "ppo", "sac")}
    return make_compare_command(replace(CompareArgs(), **sections)), rest


def compare_args(argv: list[str]):
    """The ``CompareArgs`` and ``--out`` of an ``experiment compare`` command line (nothing
    runs): what the README's command would compute."""
    from lgtc.experiments.compare import CompareArgs

    command, rest = compare_with_preset(optional_value(argv, "--ray", "local"))
    default = command.__defaults__[0]
    out = "docs/results/compare"
    if "--out" in rest:
        i = rest.index("--out")
        out, rest = rest[i + 1], rest[:i] + rest[i + 2 :]
    args = tyro.cli(CompareArgs, default=default, args=rest)
    return args, out


def experiment_main(argv: list[str]) -> None:
    """``lgtc experiment {compare,scaling,clustering,discharge,report,replot}``."""
    from lgtc.experiments.adapt import adapt_command
    from lgtc.experiments.clustering import clustering_command
    from lgtc.experiments.compare import compare_command
    from lgtc.experiments.discharge import discharge_command
    from lgtc.experiments.reproduce import replot_command, report_command
    from lgtc.experiments.scaling import scaling_command

    if argv[:1] == ["compare"]:
        compare_command, rest = compare_with_preset(optional_value(argv[1:], "--ray", "local"))
        argv = ["compare", *rest]
    tyro.extras.subcommand_cli_from_dict(
        {
            "compare": compare_command,
            "scaling": scaling_command,
            "clustering": clustering_command,
            "discharge": discharge_command,
            "adapt": adapt_command,
            "report": report_command,
            "replot": replot_command,
        },
        prog="lgtc experiment",
        args=argv,
    )


def deploy_main(argv: list[str]) -> None:
    """``lgtc deploy sim``: the decentralized multi-process runtime (``lgtc.deploy``)."""
    from lgtc.deploy.commands import deploy_sim_command

    tyro.extras.subcommand_cli_from_dict({"sim": deploy_sim_command}, prog="lgtc deploy", args=argv)


def sweep_main(argv: list[str]) -> None:
    """``lgtc sweep``: parse the sweep's own flags; the others are ``lgtc train``'s."""
    import argparse

    from lgtc.experiments.sweep import __doc__ as doc
    from lgtc.experiments.sweep import run_sweep, sweep_table

    p = argparse.ArgumentParser(
        prog="lgtc sweep",
        description=doc.split("\n\n")[0] + " Flags not listed here are `lgtc train` flags "
        "shared by every trial (e.g. --run.total-steps 200000, --algo ippo, --preset paper).",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="FIELD=V1,V2,..",
        help="try every value of a config field (repeatable)",
    )
    p.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="FIELD=DIST",
        help="draw a field: uniform:LO:HI, loguniform:LO:HI or choice:V1,V2,..",
    )
    p.add_argument("--samples", type=int, default=1, help="draws of the --random fields")
    p.add_argument("--search-seed", type=int, default=0, help="seed of the draws")
    p.add_argument("--seeds", type=int, default=1, help="training seeds per setting")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=20,
        help="fixed-seed episodes of each trial's final evaluation",
    )
    p.add_argument("--eval-seed", type=int, default=100_000)
    p.add_argument("--out", default=None, help="output folder (default sweeps/<time>)")
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="a cluster's address (ray start --head); default: a local Ray",
    )
    p.add_argument("--workers", type=int, default=1, help="trials at once on a local Ray")
    args, train_args = p.parse_known_args(optional_value(argv, "--ray", "local"))  # fmt: skip
    base, train_args = pop_preset(train_args)
    out = args.out or time.strftime("sweeps/%Y%m%d-%H%M%S")
    swept = [_flag_of(a) for a in args.grid + args.random]
    if why := check_train_flags(train_args + swept):  # a swept field the method reads
        raise UserError(why)
    trials = run_sweep(
        base, train_args, args.grid, args.random, out, seeds=args.seeds,
        first_seed=args.first_seed, samples=args.samples, search_seed=args.search_seed,
        eval_episodes=args.eval_episodes, eval_seed=args.eval_seed, ray_address=args.ray,
        workers=args.workers,
    )  # fmt: skip
    print(sweep_table(trials) + f"[sweep] wrote {out}/sweep.json and sweep.md")


def _flag_of(assign: str) -> str:
    """``--FIELD`` of a ``FIELD=VALUES`` sweep argument."""
    return "--" + assign.split("=", 1)[0].lstrip("-").replace("_", "-")


def _one_line(event: object) -> str | None:
    """A one-line message for a tyro parse failure (None: let tyro print its own)."""
    arg = getattr(event, "argument", None)
    flag = "/".join(arg.lowered.name_or_flags) if arg is not None else None
    kind = type(event).__name__
    if kind == "InstantiationFailure":
        msg = " ".join(str(event.message).split())  # type: ignore[attr-defined]
        return f"{flag}: {msg}" if flag else msg
    if kind == "InvalidChoice":
        return f"{flag}: {event.value!r} is invalid: accepted values are {event.choices}"  # type: ignore[attr-defined]
    if kind == "UnrecognizedArgs":
        return f"unrecognized arguments: {' '.join(event.tokens)} (see --help)"  # type: ignore[attr-defined]
    if kind == "BadValue" and flag:
        return f"{flag}: missing or extra value (see --help)"
    return None


class UserError(Exception):
    """A mistake in the command line or its inputs, reported in one line (exit status 2)."""


@contextlib.contextmanager
def _short_parse_errors():
    """tyro's parse failures as ``UserError`` (tyro's private hook, where it has one)."""
    hooks = getattr(getattr(tyro, "_errors", None), "on_parse_error", None)
    if hooks is None:
        yield
        return

    def hook(event: object) -> None:
        if (msg := _one_line(event)) is not None:
            raise UserError(msg)

    with hooks(hook):
        yield


def _user_errors() -> tuple[type[BaseException], ...]:
    from lgtc.checkpoint import CheckpointError

    return (UserError, ValueError, CheckpointError, FileNotFoundError, NotADirectoryError)


def main(argv: list[str] | None = None) -> None:
    """``lgtc ...``: user errors print one line and exit 2 (``--debug``: the traceback)."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    if debug:
        args.remove("--debug")
        return _main(args)
    try:
        with _short_parse_errors():
            _main(args)
    except _user_errors() as e:
        from lgtc.algos.runner import RunDirError
        from lgtc.checkpoint import CheckpointError

        msg = " ".join(str(e).split()) or type(e).__name__
        from lgtc.validation import MissingExtraError

        plain = isinstance(e, (UserError, RunDirError, CheckpointError, MissingExtraError))
        hint = "" if plain else " (--debug for the traceback)"
        print(f"lgtc: error: {msg}{hint}", file=sys.stderr)
        raise SystemExit(2) from None


def _main(args: list[str]) -> None:
    if args[:1] == ["experiment"]:
        experiment_main(args[1:])
        return
    if args[:1] == ["sweep"]:
        sweep_main(args[1:])
        return
    if args[:1] == ["deploy"]:
        deploy_main(args[1:])
        return
    train = train_command
    if args[:1] == ["train"]:
        if why := check_train_flags(args[1:]):  # --preset included: not with --resume
            raise UserError(why)
        default, rest = pop_preset(args[1:])
        train, args = make_train_command(default), ["train", *rest]
    from lgtc.deploy.commands import export_command
    from lgtc.eval.commands import demo_command, eval_command, expert_command, render_command
    from lgtc.experiments.reproduce import reproduce_command

    tyro.extras.subcommand_cli_from_dict(
        {
            "train": train,
            "eval": eval_command,
            "render": render_command,
            "expert": expert_command,
            "demo": demo_command,
            "reproduce": reproduce_command,
            "export": export_command,
        },
        description="lgtc: LGTC-IPPO and friends. Also: lgtc experiment {compare,scaling,"
        "clustering,discharge,report,replot} --help, lgtc sweep --help, lgtc deploy sim --help",
        args=args,
    )


if __name__ == "__main__":
    main()
