"""Controllers: the centralized expert (paper §IV), the decentralized CBF safety filter
(paper §V), a scripted heuristic baseline and the consensus auction (docs/auction.md). Each
is a ``lgtc.env.Policy``; rollouts and metrics are ``lgtc.eval.rollout``'s.

The names are imported on first use, so that ``lgtc.control.auction`` (the per-agent auction,
pure NumPy) loads without torch on a robot."""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "AgentAuction": "auction",
    "AuctionConfig": "auction",
    "AuctionPolicy": "auction_policy",
    "CBFConfig": "cbf",
    "CBFFilter": "cbf",
    "CBFResult": "cbf",
    "SafePolicy": "cbf",
    "Expert": "expert",
    "ExpertConfig": "expert",
    "HeuristicConfig": "heuristic",
    "NearestDemandHeuristic": "heuristic",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'lgtc.control' has no attribute {name!r}")
    return getattr(importlib.import_module(f"lgtc.control.{_WHERE[name]}"), name)
