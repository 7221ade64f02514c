"""Controllers: the centralized expert (paper §IV), the decentralized CBF safety filter
(paper §V), a scripted heuristic baseline, and a generic rollout / metrics helper."""

from lgtc.control.cbf import CBFConfig, CBFFilter, CBFResult, SafePolicy
from lgtc.control.expert import Expert, ExpertConfig
from lgtc.control.heuristic import HeuristicConfig, NearestDemandHeuristic
from lgtc.control.rollout import run_episodes

__all__ = [
    "CBFConfig",
    "CBFFilter",
    "CBFResult",
    "Expert",
    "ExpertConfig",
    "HeuristicConfig",
    "NearestDemandHeuristic",
    "SafePolicy",
    "run_episodes",
]
