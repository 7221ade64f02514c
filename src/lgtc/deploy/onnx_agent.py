"""The torch-free part of an export (docs/deploy.md §1): the manifest and one agent's two graphs
in onnxruntime, what an agent process on a robot's companion computer loads (the ``robot``
extra: onnxruntime, numpy, eclipse-zenoh). ``lgtc.deploy.export`` writes the files."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

FORMAT = "lgtc-onnx-v1"
MESSAGE, STEP, TEAM, MANIFEST = "agent_message.onnx", "agent_step.onnx", "team_tick.onnx", "manifest.json"  # fmt: skip


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def ort_session(path: str | os.PathLike, threads: int = 1):
    """An onnxruntime CPU session with ``threads`` intra-op threads and no inter-op pool."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


class OnnxAgent:
    """One agent's two graphs in onnxruntime (``message``, ``step``: the protocol's calls)."""

    def __init__(self, export_dir: str | os.PathLike, threads: int = 1) -> None:
        d = Path(export_dir)
        self.manifest = load_manifest(d)
        self.has_state = self.manifest["state_dim"] > 0
        self._msg = ort_session(d / MESSAGE, threads)
        self._step = ort_session(d / STEP, threads)
        self._msg_in = {i.name for i in self._msg.get_inputs()}
        self._step_in = {i.name for i in self._step.get_inputs()}

    def message(self, pos, sup, mode, x=None) -> np.ndarray:
        feed = {"pos": _f32(pos), "supply": _f32(sup), "kind_mode": np.asarray(mode, np.int64)}
        if self.has_state:
            feed["state"] = _f32(x)
        return self._msg.run(None, {k: v for k, v in feed.items() if k in self._msg_in})[0]

    def step(self, pos, sup, cpos, cdem, crad, mode, nm, nw, x=None, bc=None):
        """The step graph; ``bc``: the consumers' broadcasts ``{name: array}`` that the
        network reads (``manifest['broadcasts']``; a missing one is an error)."""
        feed = {
            "pos": _f32(pos), "supply": _f32(sup), "consumer_pos": _f32(cpos),
            "consumer_demand": _f32(cdem), "consumer_radius": _f32(crad),
            "kind_mode": np.asarray(mode, np.int64), "nbr_msg": _f32(nm), "nbr_weight": _f32(nw),
        }  # fmt: skip
        if self.has_state:
            feed["state"] = _f32(x)
        for k in self.manifest.get("broadcasts", []):
            if bc is None or k not in bc:
                raise ValueError(f"the step graph needs the consumers' broadcast {k!r} (bc)")
            feed[k] = _f32(bc[k])
        out = self._step.run(None, {k: v for k, v in feed.items() if k in self._step_in})
        return out[0], (out[1] if self.has_state else None)


def load_manifest(export_dir: str | os.PathLike) -> dict:
    """``manifest.json`` of an export directory (checked: format and files present)."""
    d = Path(export_dir)
    p = d / MANIFEST
    if not p.is_file():
        raise FileNotFoundError(f"{d} is not an lgtc export: {MANIFEST} is missing")
    m = json.loads(p.read_text())
    if m.get("format") != FORMAT:
        raise ValueError(f"{p}: format {m.get('format')!r}, expected {FORMAT!r}")
    for g in m["graphs"].values():
        if not (d / g["file"]).is_file():
            raise FileNotFoundError(f"{d / g['file']} is missing")
    return m
