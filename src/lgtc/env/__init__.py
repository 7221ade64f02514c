"""The batched multi-resource allocation environment (docs/semantics.md §1-3)."""

from lgtc.env.config import INSTANTANEOUS, PERSISTENT, EnvConfig, RewardConfig
from lgtc.env.core import Policy, ResourceEnv
from lgtc.env.obs import Obs, flatten_obs
from lgtc.env.rewards import SATISFIED_TOL, TERMS

__all__ = [
    "INSTANTANEOUS",
    "PERSISTENT",
    "SATISFIED_TOL",
    "TERMS",
    "EnvConfig",
    "Obs",
    "Policy",
    "ResourceEnv",
    "RewardConfig",
    "flatten_obs",
]
