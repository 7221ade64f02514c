"""Training: the table of methods (``ALGOS``), their configs, the ``Trainer`` protocol that
PPO and SAC implement, and the pure losses and returns (paper §III.C, §IV, Table I).
``lgtc.algos.runner.train`` runs any of them."""

from lgtc.algos.config import PPOConfig, RunConfig, SACConfig, TrainConfig, load_train_config
from lgtc.algos.registry import ALGOS, AlgoSpec, algo_spec
from lgtc.algos.trainer import COMMON_FIELDS, EpisodeStats, Trainer

__all__ = [
    "ALGOS",
    "COMMON_FIELDS",
    "AlgoSpec",
    "EpisodeStats",
    "PPOConfig",
    "RunConfig",
    "SACConfig",
    "TrainConfig",
    "Trainer",
    "algo_spec",
    "load_train_config",
]
