"""lgtc: decentralized multi-agent, multi-resource allocation with reinforcement learning.

Implements LGTC-IPPO (IPPO with a graph neural ODE of dynamic cluster consensus), its batched
environment, the centralized MIQP expert, the baselines and the paper's evaluations.
"""

__version__ = "0.1.0"
