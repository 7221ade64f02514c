"""``lgtc deploy sim``: a decentralized run on one machine (docs/deploy.md §2), in parts.

One simulator process (this one: ``lgtc.deploy.simulator``, the environment with ``B = 1``
stepping at ``1 / dt`` = 20 Hz wall-clock; its tick notifies the observers of
``lgtc.deploy.observers``: metrics, the JSONL log, the animation, the fault injector) and one
OS process per agent (``lgtc.deploy.agent``: the exported policy in onnxruntime and the local
CBF filter), started and watched by ``lgtc.deploy.supervisor``, talking over Eclipse Zenoh on
loopback (``lgtc.deploy.transport``). The run is a ``DeployConfig`` (``lgtc.deploy.config``);
its faults are objects (``lgtc.deploy.faults``).

This module gathers the entry points.
"""

from __future__ import annotations

from lgtc.deploy.config import DYNAMICS, SCENARIOS, DeployConfig, deploy_task
from lgtc.deploy.faults import parse_fault, parse_faults
from lgtc.deploy.supervisor import AgentProcesses, group_alive, run_deploy

__all__ = [
    "DYNAMICS", "SCENARIOS", "AgentProcesses", "DeployConfig", "deploy_task", "group_alive",
    "parse_fault", "parse_faults", "run_deploy",
]  # fmt: skip
