"""The ``lgtc`` command line (tyro): ``lgtc {train,eval,render,expert,demo,reproduce,export,
sweep} --help``, ``lgtc experiment {compare,scaling,clustering,discharge,adapt,adapt-seeds,adapt-movers,
consensus,report,replot} --help``
and ``lgtc deploy sim --help``.

A user error (a bad flag value, an unknown command, a missing or corrupt run directory, N < M,
a run directory that already holds a run) prints one line, ``lgtc: error: ...``, and exits
with status 2; a failed checkpoint write prints one line and exits with status 1; ``--debug``
(anywhere on the line) shows the traceback instead. Each command line is parsed first (tyro's
messages reduced to one line), then run.
"""

from __future__ import annotations

import contextlib
import functools
import io
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Annotated, Any

import tyro

from lgtc.algos.config import SACMethod, TrainConfig
from lgtc.configio import to_dict

#: Seed of the evaluation episodes of ``lgtc train`` (the same at every checkpoint).
TRAIN_EVAL_SEED = 10_000

_TRAIN_DOC = "\n\n".join(
    " ".join(p.split())
    for p in """Train any method: ippo (the ``default`` preset's network), lgtc-ippo or momappo (the ppo section,
``lgtc train [ppo] --algo NAME --ppo.*``), vdn-sac or qmix-sac (the sac section, ``lgtc
train sac --algo NAME --sac.*``). Every config field is a flag (``--env.n-agents``,
``--run.total-steps``, ``--model.unfolds``...).

Rules: ``--preset NAME`` must come first (``default``, ``lgtc`` or ``paper``: the recipe every
other flag overrides; without it, ``default``). ``default`` is the recommended recipe (the IPPO
network, the centralized expert as a teacher for the whole run, an event in every episode, the
consumers' presence count, the discharge team trained beside the task); ``lgtc`` is the same
recipe with the paper's LGTC-IPPO network; ``paper`` is the paper's network with Table I's
settings (docs/experiments/recipes.md: the recipes tried, as flags). The
algorithm section is a union, so a flag of the other section cannot parse (``--ppo.lr`` after
``sac``); the ppo section's flags may be given without naming ``ppo``. ``--resume RUN_DIR``
refuses a flag that changes the config.

Table I's names: its rollout 6144 is ``--run.iteration-steps`` (over ``--run.num-envs``
environments, 32 in Table I); its batch 64 is ``--ppo.batch-size`` counted in chunks of
``--ppo.chunk-len`` steps of one environment (not in transitions); its 4 epochs are
``--ppo.epochs``; its SAC batch 256 is ``--sac.batch-size`` in transitions.""".split(  # noqa: SIM905
        "\n\n"
    )
)


@dataclass(frozen=True)
class TrainArgs:
    """``lgtc train``: see ``_TRAIN_DOC`` (the command's help)."""

    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")] = field(default_factory=TrainConfig)
    resume: str | None = None
    """Continue the run in this directory from its latest checkpoint with the run's own config
    (a flag that changes the config is then refused), bit for bit."""
    extend_to: int | None = None
    """With ``--resume``: first raise the run's ``total_steps`` to this, to extend a finished
    run."""
    overwrite: bool = False
    """Replace a run directory that already holds a run (refused otherwise)."""
    eval_episodes: int = 10
    """At every checkpoint, evaluate the deterministic policy on this many fixed-seed episodes
    (0: none); the metrics are logged (``eval/*``) and their demand satisfied ranks
    ``checkpoints/best``."""


class UserError(Exception):
    """A mistake in the command line or its inputs, reported in one line (exit status 2)."""


def one_line(text: str) -> str:
    """tyro's boxed message (drawn with box characters, or with dashes off a terminal) as one
    line: the first paragraph under the title, the "Error parsing" preamble dropped."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)  # colors, if any
    rows = [ln.strip().strip("│╭╮╰╯").strip() for ln in text.splitlines()]
    rows = rows[next((i for i, r in enumerate(rows) if r), len(rows)) :]
    if not rows:
        return "invalid command line (see --help)"

    def rule(r: str) -> bool:
        return len(r) > 3 and set(r) <= set("─-")

    i = 1
    while i < len(rows) and rule(rows[i]):
        i += 1
    body = []
    while i < len(rows) and rows[i] and not rule(rows[i]):
        body.append(rows[i])
        i += 1
    msg = " ".join(" ".join(body or [rows[0].strip("─ ")]).split())
    if msg.startswith("Error parsing "):
        what, _, rest = msg[len("Error parsing ") :].partition(": ")
        msg = f"{what}: {rest}" if what.startswith("-") else rest
    return f"{msg} (see --help)" if "Unrecognized" in msg or "Missing" in msg else msg


@contextlib.contextmanager
def one_line_errors() -> Iterator[None]:
    """tyro's parse failures (its message on stderr, then ``SystemExit(2)``) as a
    ``UserError`` with ``one_line`` of the message; ``--help`` exits as usual."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            yield
    except SystemExit as e:
        if e.code in (0, None):
            raise
        raise UserError(one_line(err.getvalue())) from None


def parse(f: Any, args: list[str], prog: str, **kw: Any) -> Any:
    """``tyro.cli(f, args=args)`` whose parse errors raise ``UserError`` with one line."""
    with one_line_errors():
        return tyro.cli(f, args=args, prog=prog, **kw)


def deferred(fn: Callable) -> Callable:
    """``fn`` with the same signature, returning ``lambda: fn(...)``: tyro parses its
    arguments, the command runs after the parse (outside ``parse``'s error handling)."""

    @functools.wraps(fn)
    def parse_only(*args: Any, **kw: Any) -> Callable[[], Any]:
        return lambda: fn(*args, **kw)

    return parse_only


def run_group(prog: str, commands: dict[str, Callable], args: list[str], **kw: Any) -> Any:
    """Parse ``prog SUBCOMMAND ARGS``, then run the subcommand; an unknown subcommand (with or
    without ``--help``) is a ``UserError``."""
    if args and not args[0].startswith("-") and args[0] not in commands:
        raise UserError(
            f"unknown command {prog} {args[0]!r}: accepted values are {tuple(commands)}"
        )
    cli = tyro.extras.subcommand_cli_from_dict
    with one_line_errors():
        thunk = cli({k: deferred(v) for k, v in commands.items()}, prog=prog, args=args, **kw)
    return thunk()


def pop_preset(
    args: list[str], fallback: str | None = "default"
) -> tuple[str | None, TrainConfig, list[str]]:
    """``--preset NAME`` (or ``--preset=NAME``), which must come first, taken out of the
    arguments: its name (None when not given), its config (without it, the preset
    ``fallback``, or ``TrainConfig()`` when ``fallback`` is None) and the remaining
    arguments."""
    from lgtc.algos.presets import PRESETS, preset

    name, rest = None, list(args)
    if rest[:1] == ["--preset"]:
        if len(rest) < 2:
            raise UserError(f"--preset needs one of {tuple(PRESETS)}")
        name, rest = rest[1], rest[2:]
    elif rest and rest[0].startswith("--preset="):
        name, rest = rest[0].split("=", 1)[1], rest[1:]
    if any(a == "--preset" or a.startswith("--preset=") for a in rest):
        raise UserError("--preset NAME must be the first flag (every other flag overrides it)")
    try:
        if name is None and fallback is None:
            return None, TrainConfig(), rest
        return name, preset(name or fallback), rest
    except ValueError as e:
        raise UserError(str(e)) from None


def changed_flag(default: Any, parsed: Any) -> str | None:
    """The flag of the first config field in which ``parsed`` differs from ``default``."""
    a, b = to_dict(default), to_dict(parsed)

    def walk(x: Any, y: Any, path: str) -> str | None:
        if isinstance(x, dict) and isinstance(y, dict):
            for k in list(x) + [k for k in y if k not in x]:
                if (hit := walk(x.get(k), y.get(k), f"{path}.{k}" if path else k)) is not None:
                    return hit
            return None
        return None if x == y else path

    path = walk(a, b, "")
    return None if path is None else "--" + path.replace("_", "-")


def parse_train(args: list[str], prog: str = "lgtc train") -> tuple[TrainArgs, str | None]:
    """The ``TrainArgs`` of ``lgtc train ARGS`` (nothing runs) and the preset named; the
    rules of ``--resume`` checked. Without ``--preset`` a ppo method starts from the preset
    ``default`` and a sac method from ``TrainConfig()`` (``default``'s teacher and mixed team
    sizes are ppo fields)."""
    name, base, rest = pop_preset(args, fallback=None)
    if name is None and not _names_a_sac_method(rest, prog):
        base = pop_preset([])[1]
    a = _parse_train_from(base, rest, prog)
    if a.resume is not None:
        if name is not None:
            raise UserError(
                "--preset cannot be given with --resume: a resumed run keeps its config"
            )
        if a.overwrite:
            raise UserError("--overwrite starts a new run: it cannot be given with --resume")
        if (flag := changed_flag(base, a.cfg)) is not None:
            raise UserError(
                f"{flag} cannot be given with --resume: a resumed run keeps its own config "
                "(only --extend-to STEPS may be added)"
            )
    elif a.extend_to is not None:
        raise UserError("--extend-to extends a finished run: give it with --resume RUN_DIR")
    return a, name


def _names_a_sac_method(rest: list[str], prog: str) -> bool:
    """Whether ``lgtc train REST`` parsed from ``TrainConfig()`` is a sac method (False when
    it does not parse, or asks for ``--help``: the parse from ``default`` reports it)."""
    if "--help" in rest or "-h" in rest:
        return False
    try:
        return isinstance(_parse_train_from(TrainConfig(), rest, prog).cfg.method, SACMethod)
    except (UserError, ValueError):
        return False


def _parse_train_from(base: TrainConfig, rest: list[str], prog: str) -> TrainArgs:
    """``rest`` parsed with ``base`` as the config every flag overrides."""
    cascade = (tyro.conf.CascadeSubcommandArgs,)
    default = TrainArgs(cfg=base)
    try:
        return parse(TrainArgs, rest, prog, default=default, description=_TRAIN_DOC, config=cascade)
    except UserError as e:
        section = "Unrecognized" in str(e) and ("--ppo." in str(e) or "--sac." in str(e))
        if section or "for argument '--algo'" in str(e):
            why = str(e).removesuffix(" (see --help)").rstrip(".")
            raise UserError(
                f"{why}; --ppo.* are flags of the ppo methods (lgtc-ippo, ippo, momappo), --sac.* "
                "of the sac methods, which take `sac` first (lgtc train sac --algo vdn-sac ..)"
            ) from None
        raise


def train_main(args: list[str]) -> None:
    """``lgtc train``: parse, then train."""
    from lgtc.algos.runner import train
    from lgtc.eval.policy import evaluator

    a, _ = parse_train(args)
    if a.eval_episodes < 0:
        raise ValueError(f"eval_episodes={a.eval_episodes} is invalid: accepted values are >= 0")
    ev = evaluator(a.eval_episodes, TRAIN_EVAL_SEED) if a.eval_episodes else None
    tr = train(
        None if a.resume else a.cfg, resume=a.resume, extend_to=a.extend_to,
        overwrite=a.overwrite, evaluate=ev,
    )  # fmt: skip
    where = a.resume or a.cfg.run_dir
    print(f"done: {tr.iteration} iterations, {tr.env_steps} env steps; run in {where}")


def train_command() -> None:
    """Train any method (lgtc train --help: the rules, --preset first, the ppo / sac section)."""


def optional_value(args: list[str], flag: str, default: str) -> list[str]:
    """``flag`` given without a value (last, or before another flag) gets ``default``:
    ``--ray`` alone means ``--ray local``."""
    out = []
    for i, a in enumerate(args):
        out.append(a)
        if a == flag and (i + 1 == len(args) or args[i + 1].startswith("--")):
            out.append(default)
    return out


def compare_args(argv: list[str]):
    """The ``CompareArgs`` and ``--out`` of an ``experiment compare`` command line (nothing
    runs): what the README's command would compute."""
    from lgtc.experiments.compare import compare_command_for

    seen: dict = {}
    default, rest = compare_default(argv)
    command = compare_command_for(default, on_parse=seen.update)
    run_group("lgtc experiment", {"compare": command}, ["compare", *rest])
    return seen["args"], seen["out"]


def compare_default(argv: list[str]):
    """``experiment compare``'s default ``CompareArgs`` (from ``--preset NAME``, first; without
    it ``TrainConfig()``, the paper's five methods in pure RL) and the remaining arguments
    (``--ray`` alone: ``--ray local``)."""
    from lgtc.experiments.compare import CompareArgs

    _, base, rest = pop_preset(optional_value(argv, "--ray", "local"), fallback=None)
    return CompareArgs.from_preset(base), rest


def experiment_main(argv: list[str]) -> None:
    """``lgtc experiment {compare,scaling,clustering,discharge,adapt,adapt-seeds,adapt-movers,
    consensus,report,replot}``."""
    from lgtc.experiments.adapt import adapt_command
    from lgtc.experiments.adapt_movers import adapt_movers_command
    from lgtc.experiments.adapt_seeds import adapt_seeds_command
    from lgtc.experiments.clustering import clustering_command
    from lgtc.experiments.compare import compare_command, compare_command_for
    from lgtc.experiments.consensus import consensus_command
    from lgtc.experiments.discharge import discharge_command
    from lgtc.experiments.reproduce import replot_command, report_command
    from lgtc.experiments.scaling import scaling_command

    if argv[:1] == ["compare"]:
        default, rest = compare_default(argv[1:])
        compare_command, argv = compare_command_for(default), ["compare", *rest]
    commands = {
        "compare": compare_command,
        "scaling": scaling_command,
        "clustering": clustering_command,
        "discharge": discharge_command,
        "adapt": adapt_command,
        "adapt-seeds": adapt_seeds_command,
        "adapt-movers": adapt_movers_command,
        "consensus": consensus_command,
        "report": report_command,
        "replot": replot_command,
    }
    run_group("lgtc experiment", commands, argv)


def deploy_main(argv: list[str]) -> None:
    """``lgtc deploy sim``: the decentralized multi-process runtime (``lgtc.deploy``)."""
    from lgtc.deploy.commands import deploy_sim_command

    run_group("lgtc deploy", {"sim": deploy_sim_command}, argv)


def sweep_main(argv: list[str]) -> None:
    """``lgtc sweep``: its own flags, then ``lgtc train``'s (parsed once, here)."""
    from lgtc.experiments.sweep import run_sweep, sweep_parser, sweep_table

    args, train_args = sweep_parser().parse_known_args(optional_value(argv, "--ray", "local"))
    a, _ = parse_train(train_args, prog="lgtc sweep [train flags]")
    if a.resume is not None or a.overwrite or a.extend_to is not None:
        raise UserError("lgtc sweep takes the flags of a new run (no --resume / --overwrite)")
    trials = run_sweep(a.cfg, args)
    print(sweep_table(trials) + f"[sweep] wrote {args.out}/sweep.json and sweep.md")


def _user_errors() -> tuple[type[BaseException], ...]:
    from lgtc.checkpoint import CheckpointError

    return (UserError, ValueError, CheckpointError, FileNotFoundError, NotADirectoryError)


def main(argv: list[str] | None = None) -> None:
    """``lgtc ...``: user errors print one line and exit 2, a failed checkpoint write one line
    and exit 1 (``--debug``: the traceback)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--debug" in args:
        args.remove("--debug")
        return _main(args)
    try:
        _main(args)
    except _user_errors() as e:
        from lgtc.algos.runner import RunDirError
        from lgtc.checkpoint import CheckpointError, CheckpointWriteError
        from lgtc.validation import MissingExtraError

        msg = " ".join(str(e).split()) or type(e).__name__
        plain = isinstance(e, (UserError, RunDirError, CheckpointError, MissingExtraError))
        hint = "" if plain else " (--debug for the traceback)"
        print(f"lgtc: error: {msg}{hint}", file=sys.stderr)
        raise SystemExit(1 if isinstance(e, CheckpointWriteError) else 2) from None


def _main(args: list[str]) -> None:
    groups = {"train": train_main, "experiment": experiment_main, "sweep": sweep_main,
              "deploy": deploy_main}  # fmt: skip
    if args[:1] and args[0] in groups:
        return groups[args[0]](args[1:])
    from lgtc.deploy.commands import export_command
    from lgtc.eval.commands import demo_command, eval_command, expert_command, render_command
    from lgtc.experiments.reproduce import reproduce_command

    commands = {
        "train": train_command,
        "eval": eval_command,
        "render": render_command,
        "expert": expert_command,
        "demo": demo_command,
        "reproduce": reproduce_command,
        "export": export_command,
    }
    if args and not args[0].startswith("-") and args[0] not in commands:
        raise UserError(
            f"unknown command {args[0]!r}: accepted values are {(*commands, *list(groups)[1:])}"
        )
    run_group(
        "lgtc",
        commands,
        args,
        description="lgtc: LGTC-IPPO and friends. Also: lgtc experiment {compare,scaling,"
        "clustering,discharge,adapt,adapt-seeds,adapt-movers,consensus,report,replot} --help, lgtc sweep --help, lgtc deploy sim --help",
    )


if __name__ == "__main__":
    main()
