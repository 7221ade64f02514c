"""The LGTC network (paper §III.B, docs/semantics.md §5): encoders, graph filter,
cluster-consensus cell, policy / value / vector-value networks and the contraction regularizer."""

from lgtc.models.config import ModelConfig
from lgtc.models.critics import SoftQNet
from lgtc.models.encoders import AgentEncoder, ConsumerEncoder, KindSetEncoder
from lgtc.models.graph import GraphFilter, mask_support, normalized_adjacency, out_degree_weight
from lgtc.models.lgtc_cell import CellOutput, LGTCCell
from lgtc.models.nets import Aux, LGTCNet, PolicyOutput, clip_velocity
from lgtc.models.regularizer import (
    contraction_penalty,
    contraction_rate,
    parameter_rate,
    rate_entries,
)

__all__ = [
    "AgentEncoder",
    "Aux",
    "CellOutput",
    "ConsumerEncoder",
    "GraphFilter",
    "KindSetEncoder",
    "LGTCCell",
    "LGTCNet",
    "ModelConfig",
    "PolicyOutput",
    "SoftQNet",
    "clip_velocity",
    "contraction_penalty",
    "contraction_rate",
    "mask_support",
    "normalized_adjacency",
    "out_degree_weight",
    "parameter_rate",
    "rate_entries",
]
