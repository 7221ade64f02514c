"""The ``lgtc`` command line (tyro): ``lgtc {train,eval,render,expert,demo} --help``."""

from __future__ import annotations

from typing import Annotated

import tyro

from lgtc.algos.config import TrainConfig


def train_command(
    cfg: Annotated[TrainConfig, tyro.conf.arg(name="")], resume: str | None = None
) -> None:
    """Train LGTC-IPPO or IPPO. Every config field is a flag (``--env.n-agents``,
    ``--ppo.total-steps``, ``--model.unfolds``...). ``--resume RUN_DIR`` continues a run from
    its latest checkpoint with the run's own config (other flags are then ignored)."""
    from lgtc.algos.runner import train

    tr = train(None if resume else cfg, resume=resume)
    print(
        f"done: {tr.update_idx} updates, {tr.env_steps} env steps; run in {resume or cfg.run_dir}"
    )


def main(argv: list[str] | None = None) -> None:
    from lgtc.control.commands import expert_command
    from lgtc.eval.commands import demo_command, eval_command, render_command

    tyro.extras.subcommand_cli_from_dict(
        {
            "train": train_command,
            "eval": eval_command,
            "render": render_command,
            "expert": expert_command,
            "demo": demo_command,
        },
        args=argv,
    )


if __name__ == "__main__":
    main()
