"""Training is bit-identical to the code before the trainer was rebuilt around ``Team`` and
``Teacher`` (issue 20.2): sha256 of the parameters and of the whole trainer state after two
iterations of a tiny pure-RL, guided and mixed-team-size run, against the digests recorded
with the old code (commit 0766ddc) on one machine.

Floats differ across CPUs and torch builds, so the comparison runs only where the digests
were recorded (same CPU model, instruction set and torch version; skipped elsewhere).
"""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path

import pytest
import torch

from lgtc.algos.runner import iterate, make_trainer

RECORDED = Path(__file__).parent / "data" / "trainer_hashes.json"
CASES = {
    "rl": {},
    "guided": {"teacher": "expert"},
    "mixed": {"mixed_sizes": ((5, 3), (2, 2)), "mixed_update": "turns"},  # recorded in turns
    "mixed-guided": {"teacher": "expert", "mixed_sizes": ((5, 3),), "mixed_update": "turns"},
}


def machine() -> str:
    cpu = next(
        (ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
         if ln.startswith("model name")),
        platform.processor(),
    ) if Path("/proc/cpuinfo").exists() else platform.processor()  # fmt: skip
    return (
        f"{platform.machine()} {cpu} {torch.backends.cpu.get_cpu_capability()} {torch.__version__}"
    )


def digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k in sorted(tensors):
        t = tensors[k].detach().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


#: Env state tensors that later changes added to the checkpoint (they did not exist when the
#: digests were recorded): left out of the ``state`` digest, checked for their neutral value.
ADDED_AFTER_RECORDING = {
    "assign_gap": 0.0,  # the 'bounded' solver's gap (0: exact)
    # lgtc.env.events, none configured: no event step, kind, agents or consumer
    **dict.fromkeys(("event_step", "event_kind", "event_agents", "event_consumer"), -1),
    **dict.fromkeys(("event_score", "event_demand", "event_done"), 0),
}


def run_digests(cfg) -> dict[str, str]:
    tr = make_trainer(cfg)
    for _ in range(2):
        iterate(tr)
    params = {f"policy.{k}": v for k, v in tr.policy.state_dict().items()}
    params.update({f"value.{k}": v for k, v in tr.value.state_dict().items()})
    tensors, meta = tr.state_dict()
    for k in [k for k in tensors if k.rsplit(".", 1)[-1] in ADDED_AFTER_RECORDING]:
        t = tensors.pop(k)
        assert torch.all(t == ADDED_AFTER_RECORDING[k.rsplit(".", 1)[-1]]), k
    return {
        "params": digest(params),
        "state": digest(tensors),
        "meta": hashlib.sha256(json.dumps(meta).encode()).hexdigest(),
    }


def recorded() -> dict:
    return json.loads(RECORDED.read_text()) if RECORDED.exists() else {}


@pytest.mark.parametrize("case", list(CASES))
def test_training_is_bit_identical_to_the_recorded_run(tiny_config, tmp_path, case):
    rec = recorded()
    if rec.get("machine") != machine():
        pytest.skip(f"digests recorded on {rec.get('machine')!r}, this is {machine()!r}")
    got = run_digests(tiny_config(tmp_path, total=2 * 64, **CASES[case]))
    assert got == rec["cases"][case]
