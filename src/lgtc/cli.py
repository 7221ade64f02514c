"""The ``lgtc`` command line (tyro): ``lgtc {train,eval,render,expert,demo,reproduce} --help``
and ``lgtc experiment {compare,scaling,clustering,discharge,report,replot} --help``."""

from __future__ import annotations

from typing import Annotated

import tyro

from lgtc.algos.config import TrainConfig


def train_command(
    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")], resume: str | None = None
) -> None:
    """Train any method (lgtc-ippo, ippo, momappo, vdn-sac, qmix-sac). Every config field is a flag (``--env.n-agents``,
    ``--ppo.total-steps``, ``--model.unfolds``...). ``--resume RUN_DIR`` continues a run from
    its latest checkpoint with the run's own config (other flags are then ignored)."""
    from lgtc.algos.runner import train

    tr = train(None if resume else cfg, resume=resume)
    print(
        f"done: {tr.update_idx} updates, {tr.env_steps} env steps; run in {resume or cfg.run_dir}"
    )


def experiment_main(argv: list[str]) -> None:
    """``lgtc experiment {compare,scaling,clustering,discharge,report,replot}``."""
    from lgtc.eval.compare import compare_command
    from lgtc.eval.experiments.clustering import clustering_command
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


def main(argv: list[str] | None = None) -> None:
    import sys

    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["experiment"]:
        experiment_main(args[1:])
        return
    from lgtc.control.commands import expert_command
    from lgtc.eval.commands import demo_command, eval_command, render_command
    from lgtc.eval.experiments.reproduce import reproduce_command

    tyro.extras.subcommand_cli_from_dict(
        {
            "train": train_command,
            "eval": eval_command,
            "render": render_command,
            "expert": expert_command,
            "demo": demo_command,
            "reproduce": reproduce_command,
        },
        description="lgtc: LGTC-IPPO and friends. Also: lgtc experiment {compare,scaling,"
        "clustering,discharge,report,replot} --help",
        args=args,
    )


if __name__ == "__main__":
    main()
