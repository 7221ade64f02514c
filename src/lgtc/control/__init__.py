"""Controllers: the centralized expert (paper §IV), the decentralized CBF safety filter
(paper §V) and a scripted heuristic baseline. Each is a ``lgtc.env.Policy``; rollouts and
metrics are ``lgtc.eval.rollout``'s."""

from lgtc.control.cbf import CBFConfig, CBFFilter, CBFResult, SafePolicy
from lgtc.control.expert import Expert, ExpertConfig
from lgtc.control.heuristic import HeuristicConfig, NearestDemandHeuristic

__all__ = [
    "CBFConfig",
    "CBFFilter",
    "CBFResult",
    "Expert",
    "ExpertConfig",
    "HeuristicConfig",
    "NearestDemandHeuristic",
    "SafePolicy",
]
