"""The batched multi-resource allocation environment (SPEC §1-3)."""

from lgtc.env.config import INSTANTANEOUS, PERSISTENT, EnvConfig, RewardConfig
from lgtc.env.core import ResourceEnv
from lgtc.env.obs import Obs, flatten_obs
from lgtc.env.rewards import TERMS

__all__ = [
    "INSTANTANEOUS",
    "PERSISTENT",
    "TERMS",
    "EnvConfig",
    "Obs",
    "ResourceEnv",
    "RewardConfig",
    "flatten_obs",
]
