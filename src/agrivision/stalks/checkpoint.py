"""Checkpoints of the StalkNet networks, tagged with their task so a detector is never loaded
as a segmenter (or a crop-row segmenter as either).

A checkpoint is ``torch.save`` of a dict, written atomically::

    {"task": "stalk-detector" | "stalk-snip-segmenter" | "stalk-image-segmenter",
     "config": <the stage config as a dict>, "model_state": <state dict>,
     "history": [<per-epoch dicts>], "meta": {<anything else>}}
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from agrivision.errors import DataFormatError
from agrivision.io.atomic import atomic_path

#: Tasks a StalkNet checkpoint can hold.
DETECTOR_TASK = "stalk-detector"
SNIP_SEGMENTER_TASK = "stalk-snip-segmenter"
IMAGE_SEGMENTER_TASK = "stalk-image-segmenter"
TASKS = (DETECTOR_TASK, SNIP_SEGMENTER_TASK, IMAGE_SEGMENTER_TASK)


#: ONNX opset of the exported networks (torch's TorchScript exporter handles torchvision's Faster
#: R-CNN and FCN at 17).
ONNX_OPSET = 17
#: Metadata keys of an exported ``.onnx`` file: its task and its config (JSON), so one reader
#: tells a detector from a segmenter.
META_TASK = "agrivision.task"
META_CONFIG = "agrivision.config"


def ort_session(path: str | os.PathLike[str], num_threads: int = 0) -> Any:
    """An ONNX Runtime CPU session with every graph optimisation (``num_threads`` intra-op
    threads, 0: the runtime's default).

    Raises:
        DataFormatError: a missing file, or one ONNX Runtime cannot load.
    """
    import onnxruntime as ort

    source = Path(path)
    if not source.is_file():
        raise DataFormatError(f"{source}: ONNX model not found")
    opts = ort.SessionOptions()
    if num_threads:
        opts.intra_op_num_threads = int(num_threads)
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    try:
        return ort.InferenceSession(str(source), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise DataFormatError(f"{source}: not a loadable ONNX model "
                              f"({str(err).strip().splitlines()[0][:200]})") from err


def onnx_config(session: Any, path: str | os.PathLike[str], task: str) -> dict[str, Any]:
    """The config stored in an exported model of ``task`` (its metadata, see :data:`META_TASK`).

    Raises:
        DataFormatError: a model of another task, or metadata that is not JSON.
    """
    import json

    source = Path(path)
    meta = session.get_modelmeta().custom_metadata_map
    found = meta.get(META_TASK, "unknown")
    if found != task:
        raise DataFormatError(f"{source}: a {found} ONNX model; expected a {task} ONNX model")
    try:
        raw = json.loads(meta.get(META_CONFIG, ""))
    except json.JSONDecodeError as err:
        raise DataFormatError(f"{source}: ONNX metadata {META_CONFIG} is not JSON") from err
    if not isinstance(raw, dict):
        raise DataFormatError(f"{source}: ONNX metadata {META_CONFIG} is not a mapping")
    return raw


def save_checkpoint(path: str | os.PathLike[str], task: str, config: dict[str, Any],
                    model_state: dict[str, Any], history: list[dict[str, float]] | None = None,
                    meta: dict[str, Any] | None = None) -> Path:
    """Write a tagged checkpoint atomically; returns its path."""
    import torch

    if task not in TASKS:
        raise ValueError(f"task: expected one of {', '.join(TASKS)}, got {task!r}")
    target = Path(path)
    payload = {"task": task, "config": dict(config), "model_state": model_state,
               "history": list(history or []), "meta": dict(meta or {})}
    with atomic_path(target) as tmp:
        torch.save(payload, tmp)
    return target


def _load(source: Path) -> Any:
    import torch

    if not source.is_file():
        raise DataFormatError(f"{source}: checkpoint not found")
    try:
        return torch.load(source, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a bad file
        raise DataFormatError(f"{source}: not a readable torch checkpoint "
                              f"({type(err).__name__})") from err


def read_checkpoint(path: str | os.PathLike[str], task: str) -> dict[str, Any]:
    """Read a checkpoint of ``task``.

    Raises:
        DataFormatError: a missing or unreadable file, not an agrivision checkpoint, or one of
            another task (the message names the file, the task found and the task expected).
    """
    source = Path(path)
    ckpt = _load(source)
    if not isinstance(ckpt, dict) or "model_state" not in ckpt:
        raise DataFormatError(f"{source}: not an agrivision checkpoint (no model_state)")
    found = ckpt.get("task")
    if found is None:
        found = "crop-row segmenter" if "class_names" in ckpt else "unknown"
    if found != task:
        raise DataFormatError(f"{source}: a {found} checkpoint; expected a {task} checkpoint")
    if not isinstance(ckpt.get("config"), dict):
        raise DataFormatError(f"{source}: checkpoint has no config")
    return ckpt


def checkpoint_task(path: str | os.PathLike[str]) -> str:
    """The task of a StalkNet checkpoint (one of :data:`TASKS`).

    Raises:
        DataFormatError: unreadable, or not a StalkNet checkpoint.
    """
    source = Path(path)
    ckpt = _load(source)
    task = ckpt.get("task") if isinstance(ckpt, dict) else None
    if task not in TASKS:
        raise DataFormatError(f"{source}: not a StalkNet checkpoint (expected one of {', '.join(TASKS)})")
    return str(task)


__all__ = ["ONNX_OPSET", "META_TASK", "META_CONFIG", "ort_session", "onnx_config", "checkpoint_task",
           "DETECTOR_TASK", "SNIP_SEGMENTER_TASK", "IMAGE_SEGMENTER_TASK", "TASKS", "save_checkpoint",
           "read_checkpoint"]
