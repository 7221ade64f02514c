"""The ``lgtc`` command line (tyro): ``lgtc {train,eval,render,expert,demo,reproduce,export}
--help``, ``lgtc experiment {compare,scaling,clustering,discharge,report,replot} --help`` and
``lgtc deploy sim --help``."""

from __future__ import annotations

import sys
from typing import Annotated

import tyro

from lgtc.algos.config import TrainConfig
from lgtc.algos.registry import ALGOS, TRAINER_NAMES

#: Flags ``train --resume`` accepts besides itself (a resumed run keeps its own config).
_RESUME_FLAGS = ("--resume", "--extend-to", "--extend_to")


def make_train_command(default: TrainConfig):
    """The ``train`` subcommand with ``default`` as the config every flag overrides."""

    def train_command(
        cfg: Annotated[TrainConfig, tyro.conf.arg(name="")] = default,
        resume: str | None = None,
        extend_to: int | None = None,
    ) -> None:
        """Train any method (lgtc-ippo, ippo, momappo, vdn-sac, qmix-sac). Every config field is
        a flag (``--env.n-agents``, ``--run.total-steps``, ``--model.unfolds``...); the flags of
        ``--ppo.*`` are for the PPO methods and ``--sac.*`` for the SAC ones. ``--preset NAME``
        (first) starts from a named recipe instead of the default: ``paper`` is the paper's
        network with Table I's settings (``lgtc.algos.presets``).

        ``--resume RUN_DIR`` continues a run from its latest checkpoint with the run's own config
        (any other flag is then an error), bit for bit; ``--extend-to STEPS`` with it first raises
        the run's ``total_steps`` to STEPS, to extend a finished run."""
        from lgtc.algos.runner import train

        tr = train(None if resume else cfg, resume=resume, extend_to=extend_to)
        where = resume or cfg.run_dir
        print(f"done: {tr.iteration} iterations, {tr.env_steps} env steps; run in {where}")

    return train_command


train_command = make_train_command(TrainConfig())


def pop_preset(args: list[str]) -> tuple[TrainConfig, list[str]]:
    """``--preset NAME`` (or ``--preset=NAME``) taken out of ``train``'s arguments: the preset's
    config and the remaining arguments. Without it, the default config."""
    from lgtc.algos.presets import PRESETS, preset

    rest, name = [], "default"
    it = iter(range(len(args)))
    for i in it:
        a = args[i]
        if a == "--preset":
            if i + 1 >= len(args):
                raise SystemExit(f"lgtc train: error: --preset needs one of {tuple(PRESETS)}")
            name = args[i + 1]
            next(it, None)
        elif a.startswith("--preset="):
            name = a.split("=", 1)[1]
        else:
            rest.append(a)
    try:
        return preset(name), rest
    except ValueError as e:
        raise SystemExit(f"lgtc train: error: {e}") from None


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


def experiment_main(argv: list[str]) -> None:
    """``lgtc experiment {compare,scaling,clustering,discharge,report,replot}``."""
    from lgtc.eval.experiments.clustering import clustering_command
    from lgtc.eval.experiments.compare import compare_command
    from lgtc.eval.experiments.discharge import discharge_command
    from lgtc.eval.experiments.reproduce import replot_command, report_command
    from lgtc.eval.experiments.scaling import scaling_command

    tyro.extras.subcommand_cli_from_dict(
        {
            "compare": compare_command,
            "scaling": scaling_command,
            "clustering": clustering_command,
            "discharge": discharge_command,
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


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["experiment"]:
        experiment_main(args[1:])
        return
    if args[:1] == ["deploy"]:
        deploy_main(args[1:])
        return
    train = train_command
    if args[:1] == ["train"]:
        if "--resume" in _flag_names(args[1:]) and "--preset" in _flag_names(args[1:]):
            raise SystemExit("lgtc train: error: --preset cannot be given with --resume")
        default, rest = pop_preset(args[1:])
        if why := check_train_flags(rest):
            raise SystemExit(f"lgtc train: error: {why}")
        train, args = make_train_command(default), ["train", *rest]
    from lgtc.deploy.commands import export_command
    from lgtc.eval.commands import demo_command, eval_command, expert_command, render_command
    from lgtc.eval.experiments.reproduce import reproduce_command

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
        "clustering,discharge,report,replot} --help; lgtc deploy sim --help",
        args=args,
    )


if __name__ == "__main__":
    main()
