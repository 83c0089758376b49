"""Stalk / background segmentation of detected snips with an FCN (Baweja et al. 2017 Sec. 3.3).

Baweja et al. 2017 cut every Faster R-CNN box out of the image (a "snip"), send it alone to an
FCN (Long et al. 2015) that labels each pixel stalk or background -- one stalk per box, so a
binary problem without instances -- and fine-tune a pretrained FCN on about 100 labelled snips.
For comparison they train an FCN on whole images (about 250 labelled stalks), which measures
widths worse. Both are here: the per-snip FCN (checkpoint task ``SNIP_SEGMENTER_TASK``, network
input ``config.snip_size``) and the whole-image FCN (``IMAGE_SEGMENTER_TASK``, input
``config.image_size``), the same networks and training, only the input differs.

Networks (:func:`build_stalk_segmenter`; both are torchvision's ``FCN`` class -- a backbone, an
``FCNHead`` and a bilinear upsampling of the logits to the input size -- with 2 classes):

``fcn-resnet50``
    torchvision's ``fcn_resnet50``: ResNet50 with ``layer3`` and ``layer4`` dilated instead of
    strided (output stride 8), 2048 channels into the head.

``fcn-resnet18``
    ResNet18's stem, ``layer1`` and ``layer2``, with ``layer2``'s stride replaced by dilation
    (output stride 4, 128 channels into the head; 0.72 M parameters). Why: a stalk fills about
    half of its snip, 12 to 20 px of a 32 px wide network input, and the FCN places the stalk's
    two edges only by bilinearly interpolating the logits of its one feature map. Measured on the
    overfit of ``tests/stalks/test_snips.py`` (8 snips of 128x64 px, input 64x32, 50 epochs of
    batch 2 at lr 3e-3 without zoom, seed 0; worst snip's stalk IoU / worst error of the mean
    width): ``layer4`` at ResNet18's native stride 32 (a single feature column) learnt nothing
    (IoU 0); ``layer3``, stride 16: 0 (mean 0.30); ``layer2``, stride 8: 0.875 / 2.1 px;
    ``layer3`` dilated to stride 8: 0.81 / 3.6 px; ``layer2`` and ``layer3`` dilated to stride 4:
    0.952 / 0.88 px in 3 times the time; ``layer2`` dilated to stride 4 (ours): 0.965 / 0.62 px
    (seeds 0 to 4: IoU >= 0.964, widths within 0.62 px). Layers 3 and 4 hold 10.5 M of
    ResNet18's 11.7 M parameters and their receptive fields exceed a whole snip, so dropping them
    loses no context at the snip's scale. torchvision's ``replace_stride_with_dilation`` is not
    implemented for ResNet's basic blocks; the dilation is set on the convolutions as in the
    dilated residual networks of Yu et al. 2017 (first block: stride 1, its first convolution
    dilated by half the rate; the other blocks: both convolutions dilated).

``pretrained=True`` loads torchvision's ImageNet backbone weights through its weights enums (a
download); otherwise everything trains from scratch. Inputs are normalised like every model of
the library (:func:`agrivision.learn.data.normalize`: ImageNet mean / std).

Training (:func:`train_snip_segmenter`): every snip is resized to the network input (bilinear,
Pillow) and its mask with nearest neighbour, then per epoch augmented (colour jitter, horizontal
flip, a zoom about the centre by ``1 +- scale_jitter``), cross-entropy (optionally class-balanced),
Adam with a cosine or constant learning rate; the last epoch's weights are kept, with the
BatchNorm running statistics re-estimated on the unaugmented snips.

Inference (:class:`StalkSegmenter`, from :func:`load_stalk_segmenter`, torch or ONNX Runtime):
each snip is resized to the network input, the stalk probability (softmax over the two logits)
is resized back to the snip's own size **bilinearly** and thresholded at 0.5 -- so a mask keeps
sub-pixel edge positions instead of the network grid's nearest-neighbour steps, which matters for
a width of 10 to 40 px.

Coordinates: images are indexed ``[v, u]`` (row, column); boxes are ``[u0, v0, u1, v1]`` in the
pixel-edge convention of :mod:`agrivision.stalks.detector` (a box covers columns
``floor(u0) .. ceil(u1) - 1`` and rows ``floor(v0) .. ceil(v1) - 1``); a snip's ``origin`` is
``(u, v)`` of its top-left pixel in the image, as :func:`agrivision.stalks.width.stalk_width`
takes it.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike, NDArray
from pydantic import ValidationError
from torch import nn

from agrivision.config import StalkSegmenterConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.io.atomic import atomic_path
from agrivision.learn.data import colour_jitter, normalize, resize_image, resize_mask
from agrivision.stalks.checkpoint import (
    IMAGE_SEGMENTER_TASK,
    META_CONFIG,
    META_TASK,
    ONNX_OPSET,
    SNIP_SEGMENTER_TASK,
    onnx_config,
    ort_session,
    read_checkpoint,
    save_checkpoint,
)

#: Classes of the FCN: 0 background, 1 stalk (Baweja et al. 2017: a binary mask per snip).
NUM_CLASSES = 2
STALK_CLASS = 1
#: A pixel is stalk when its stalk probability exceeds this (the two-class argmax; ties go to
#: the background, as ``argmax`` gives them to class 0).
PROBABILITY_THRESHOLD = 0.5
#: Tasks a stalk segmenter can be trained for (the checkpoint tag).
SEGMENTER_TASKS = (SNIP_SEGMENTER_TASK, IMAGE_SEGMENTER_TASK)
#: fcn-resnet18: the ResNet18 stage whose output feeds the FCN head, its channels, and the
#: dilation that replaces its stride (output stride 4; module docstring for the measurements).
RESNET18_RETURN_LAYER = "layer2"
RESNET18_RETURN_CHANNELS = 128
RESNET18_DILATION = 2
#: Training snips (at most) whose batches re-estimate the BatchNorm running statistics after
#: training: from scratch the weights move fast and the running averages (momentum 0.1) lag
#: them, so eval mode would segment with statistics of older weights.
BN_RECALIBRATION_SNIPS = 512
#: Names of the ONNX graph's input ``(N, 3, H, W)`` and output ``(N, 2, H, W)``.
ONNX_INPUT = "image"
ONNX_OUTPUT = "logits"
#: Image backends of :func:`load_stalk_segmenter`.
BACKENDS = ("torch", "onnx")
#: Seeds are reduced modulo this before seeding numpy (which refuses negative seeds).
_SEED_MODULUS = 1 << 64

#: ``(epoch, epochs, loss)`` after every epoch (1-based epoch, that epoch's mean loss).
Progress = Callable[[int, int, float], None]
UInt8Array = NDArray[np.uint8]
Float32Array = NDArray[np.float32]
SnipMask = tuple[UInt8Array, tuple[int, int]]

__all__ = ["BACKENDS", "NUM_CLASSES", "PROBABILITY_THRESHOLD", "STALK_CLASS", "SkippedSnip",
           "StalkSegmenter", "build_stalk_segmenter", "cut_snip", "export_segmenter_onnx",
           "load_stalk_segmenter", "network_input_size", "segment_boxes", "stalk_masks_from_image",
           "train_snip_segmenter"]


# ------------------------------------------------------------------------------------------
# Snips
# ------------------------------------------------------------------------------------------

def cut_snip(image: ArrayLike, box: ArrayLike, pad_px: int) -> tuple[NDArray[Any], tuple[int, int]]:
    """Cut a box, grown by ``pad_px`` on every side and clipped to the image, out of an image.

    Pixel-edge convention: the box ``[u0, v0, u1, v1]`` covers columns
    ``floor(u0) .. ceil(u1) - 1`` and rows ``floor(v0) .. ceil(v1) - 1``; padding moves each edge
    outwards by ``pad_px`` whole pixels.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` array (an RGB image or a mask).
        box: ``(4,)`` ``[u0, v0, u1, v1]`` (px), ``u1 >= u0``, ``v1 >= v0``.
        pad_px: margin (px, >= 0).

    Returns:
        ``(snip, (u0, v0))``: a copy of the ``(h, w[, C])`` crop and the column / row of its
        top-left pixel in ``image``.

    Raises:
        ConfigError: ``pad_px`` not an integer >= 0.
        DataFormatError: not an image; a box that is not 4 finite numbers with ``u1 >= u0``,
            ``v1 >= v0``; or a snip smaller than 1 px in either direction after clipping (a box
            beyond the image, or an empty box without padding).
    """
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise DataFormatError(f"image: expected an (H, W) or (H, W, C) array, got shape {arr.shape}")
    if isinstance(pad_px, bool) or not isinstance(pad_px, int | np.integer) or pad_px < 0:
        raise ConfigError(f"pad_px: expected an integer >= 0, got {pad_px!r}")
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] < b[0] or b[3] < b[1]:
        raise DataFormatError(f"box: expected finite [u0, v0, u1, v1] with u1 >= u0 and v1 >= v0, "
                              f"got {np.asarray(box).tolist()}")
    h, w = arr.shape[:2]
    pad = int(pad_px)
    u0, v0 = max(math.floor(b[0]) - pad, 0), max(math.floor(b[1]) - pad, 0)
    u1, v1 = min(math.ceil(b[2]) + pad, w), min(math.ceil(b[3]) + pad, h)
    if u1 - u0 < 1 or v1 - v0 < 1:
        raise DataFormatError(f"box {b.tolist()} (padded by {pad} px): no pixel of the {h}x{w} (HxW) "
                              "image inside it")
    return arr[v0:v1, u0:u1].copy(), (int(u0), int(v0))


def _check_rgb(image: Any, name: str) -> UInt8Array:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise DataFormatError(f"{name}: expected an (h, w, 3) uint8 RGB array, got shape {arr.shape} "
                              f"dtype {arr.dtype}")
    return arr


def _check_snip_size(shape: Sequence[int], min_snip_px: int, name: str) -> None:
    if min(shape[0], shape[1]) < min_snip_px:
        raise DataFormatError(f"{name}: a {shape[0]}x{shape[1]} px (HxW) snip is smaller than "
                              f"min_snip_px = {min_snip_px}")


def network_input_size(config: StalkSegmenterConfig, task: str) -> tuple[int, int]:
    """``(H, W)`` of the network input: ``config.snip_size`` for the per-snip FCN,
    ``config.image_size`` for the whole-image FCN.

    Raises:
        ConfigError: an unknown task.
    """
    _check_task(task)
    size = config.snip_size if task == SNIP_SEGMENTER_TASK else config.image_size
    return int(size[0]), int(size[1])


def _check_task(task: str) -> None:
    if task not in SEGMENTER_TASKS:
        raise ConfigError(f"task: expected one of {', '.join(SEGMENTER_TASKS)}, got {task!r}")


# ------------------------------------------------------------------------------------------
# Networks
# ------------------------------------------------------------------------------------------

def _dilate_basic_layer(layer: Any, dilation: int) -> None:
    """Replace the stride of a ResNet stage of basic blocks by dilation (Yu et al. 2017): the
    first block gets stride 1 and its first convolution half the rate, the other convolutions the
    full rate; paddings follow the dilation so the map keeps its size."""
    first = layer[0]
    first.conv1.stride = (1, 1)
    if first.downsample is not None:
        first.downsample[0].stride = (1, 1)
    half = max(dilation // 2, 1)
    first.conv1.dilation, first.conv1.padding = (half, half), (half, half)
    first.conv2.dilation, first.conv2.padding = (dilation, dilation), (dilation, dilation)
    for block in list(layer)[1:]:
        for conv in (block.conv1, block.conv2):
            conv.dilation, conv.padding = (dilation, dilation), (dilation, dilation)


def _fcn_resnet18(pretrained: bool) -> Any:
    from torchvision.models import ResNet18_Weights, resnet18
    from torchvision.models._utils import IntermediateLayerGetter
    from torchvision.models.segmentation.fcn import FCN, FCNHead

    backbone = resnet18(weights=ResNet18_Weights.IMAGENET1K_V1 if pretrained else None)
    _dilate_basic_layer(backbone.layer2, RESNET18_DILATION)
    body = IntermediateLayerGetter(backbone, return_layers={RESNET18_RETURN_LAYER: "out"})
    return FCN(body, FCNHead(RESNET18_RETURN_CHANNELS, NUM_CLASSES), None)


def _fcn_resnet50(pretrained: bool) -> Any:
    from torchvision.models import ResNet50_Weights
    from torchvision.models.segmentation import fcn_resnet50

    return fcn_resnet50(weights=None, weights_backbone=ResNet50_Weights.IMAGENET1K_V1 if pretrained else None,
                        num_classes=NUM_CLASSES, aux_loss=False)


class StalkFCN(nn.Module):
    """torchvision's FCN with its ``{"out": logits}`` dict unwrapped (a plain tensor output for
    the ONNX export)."""

    def __init__(self, fcn: nn.Module) -> None:
        super().__init__()
        self.fcn = fcn

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 3, h, w)`` -> ``(N, 2, h, w)`` logits."""
        return self.fcn(x)["out"]


def build_stalk_segmenter(config: StalkSegmenterConfig) -> nn.Module:
    """The configured FCN (module docstring), returning a logits tensor.

    Args:
        config: ``model`` (``fcn-resnet18`` | ``fcn-resnet50``) and ``pretrained``.

    Returns:
        A module mapping ``(N, 3, h, w)`` normalised float32 to ``(N, 2, h, w)`` logits
        (background, stalk) at the input size.

    Raises:
        ConfigError: ``pretrained`` weights that cannot be loaded (no network, no cache).
    """
    builder = _fcn_resnet50 if config.model == "fcn-resnet50" else _fcn_resnet18
    try:
        fcn = builder(config.pretrained)
    except OSError as err:  # urllib's URLError is an OSError
        raise ConfigError(f"stalk_segmenter.pretrained: torchvision's ImageNet weights for {config.model} "
                          f"could not be loaded ({err})") from err
    return StalkFCN(fcn)


# ------------------------------------------------------------------------------------------
# Inference
# ------------------------------------------------------------------------------------------

def _network_input(snip: UInt8Array, size: tuple[int, int]) -> Float32Array:
    """``(h, w, 3)`` uint8 -> ``(3, H, W)`` float32 at the network input size."""
    return normalize(resize_image(snip, size))


def _stalk_probability(logits: Float32Array) -> Float32Array:
    """``(N, 2, H, W)`` logits -> ``(N, H, W)`` softmax probability of the stalk class
    (``sigmoid(l1 - l0)`` written with tanh, which does not overflow)."""
    diff = logits[:, STALK_CLASS].astype(np.float32) - logits[:, 1 - STALK_CLASS].astype(np.float32)
    return (np.float32(0.5) * (np.float32(1.0) + np.tanh(np.float32(0.5) * diff))).astype(np.float32)


class _Backend(Protocol):
    def logits(self, batch: Float32Array) -> Float32Array:
        """``(N, 3, H, W)`` float32 -> ``(N, 2, H, W)`` float32 logits."""


class _TorchBackend:
    def __init__(self, model: Any) -> None:
        self.model = model.eval()

    def logits(self, batch: Float32Array) -> Float32Array:
        with torch.inference_mode():
            return self.model(torch.from_numpy(batch)).numpy()


class _OnnxBackend:
    def __init__(self, session: Any) -> None:
        self.session = session

    def logits(self, batch: Float32Array) -> Float32Array:
        return np.asarray(self.session.run([ONNX_OUTPUT], {ONNX_INPUT: batch})[0], dtype=np.float32)


class StalkSegmenter:
    """A trained stalk FCN (build it with :func:`load_stalk_segmenter`).

    Attributes:
        config: the segmenter's config.
        task: ``SNIP_SEGMENTER_TASK`` or ``IMAGE_SEGMENTER_TASK``.
        input_size: ``(H, W)`` of the network input.
        backend: ``"torch"`` or ``"onnx"``.
        source: the checkpoint or ONNX file.
    """

    def __init__(self, backend: _Backend, config: StalkSegmenterConfig, task: str, backend_name: str,
                 source: Path) -> None:
        self._backend = backend
        self.config = config
        self.task = task
        self.input_size = network_input_size(config, task)
        self.backend = backend_name
        self.source = source

    def probabilities(self, snips: Sequence[UInt8Array]) -> list[Float32Array]:
        """Stalk probability of every pixel of every snip.

        Snips are resized to :attr:`input_size` and run in batches of
        ``config.inference_batch``; each probability map is resized back bilinearly to its
        snip's size.

        Args:
            snips: ``(h, w, 3)`` uint8 RGB snips (whole images for the whole-image FCN), any sizes.

        Returns:
            one ``(h, w)`` float32 map in [0, 1] per snip.

        Raises:
            DataFormatError: a snip that is not ``(h, w, 3)`` uint8, or smaller than
                ``config.min_snip_px`` in either direction (named by its index; nothing is run).
        """
        name = "snips" if self.task == SNIP_SEGMENTER_TASK else "images"
        checked = [_check_rgb(s, f"{name}[{i}]") for i, s in enumerate(snips)]
        for i, snip in enumerate(checked):
            _check_snip_size(snip.shape, self.config.min_snip_px, f"{name}[{i}]")
        out: list[Float32Array] = []
        step = self.config.inference_batch
        for first in range(0, len(checked), step):
            chunk = checked[first:first + step]
            batch = np.stack([_network_input(s, self.input_size) for s in chunk])
            probs = _stalk_probability(self._backend.logits(batch))
            for snip, prob in zip(chunk, probs, strict=True):
                h, w = snip.shape[:2]
                if (h, w) != prob.shape:
                    # cv2's bilinear is pixel-centre aligned (torch's align_corners=False).
                    prob = cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR)
                out.append(np.clip(prob, 0.0, 1.0).astype(np.float32))
        return out

    def __call__(self, snips: Sequence[UInt8Array]) -> list[UInt8Array]:
        """Stalk masks: :meth:`probabilities` above :data:`PROBABILITY_THRESHOLD`.

        Returns:
            one ``(h, w)`` uint8 mask (1 stalk, 0 background) per snip, at the snip's size.

        Raises:
            DataFormatError: as :meth:`probabilities`.
        """
        return [(p > PROBABILITY_THRESHOLD).astype(np.uint8) for p in self.probabilities(snips)]


def _config_from(source: Path, raw: Any) -> StalkSegmenterConfig:
    try:
        return StalkSegmenterConfig.model_validate(raw)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "config"
        raise DataFormatError(f"{source}: bad stalk segmenter config ({where}: {first['msg']})") from err


def _load_torch_model(path: str | os.PathLike[str], task: str) -> tuple[Any, StalkSegmenterConfig]:
    source = Path(path)
    ckpt = read_checkpoint(source, task)
    config = _config_from(source, ckpt["config"])
    # The checkpoint holds every weight: never download the ImageNet ones to overwrite them.
    model = build_stalk_segmenter(config.model_copy(update={"pretrained": False}))
    try:
        model.load_state_dict(ckpt["model_state"])
    except (RuntimeError, KeyError, TypeError) as err:
        raise DataFormatError(f"{source}: weights do not fit a {config.model} stalk segmenter "
                              f"({str(err).strip().splitlines()[0]})") from err
    return model.eval(), config


def load_stalk_segmenter(path: str | os.PathLike[str], backend: str = "torch",
                         task: str = SNIP_SEGMENTER_TASK, num_threads: int = 0) -> StalkSegmenter:
    """Load a stalk segmenter for inference.

    Args:
        path: a checkpoint of :func:`train_snip_segmenter` (``backend="torch"``) or an ``.onnx``
            file of :func:`export_segmenter_onnx` (``backend="onnx"``, ONNX Runtime on the CPU).
        backend: ``"torch"`` or ``"onnx"``.
        task: the task the file must hold (``SNIP_SEGMENTER_TASK`` or ``IMAGE_SEGMENTER_TASK``).
        num_threads: intra-op threads (0: the library's default). For torch this sets
            ``torch.set_num_threads``, which is process-wide.

    Returns:
        a :class:`StalkSegmenter`.

    Raises:
        ConfigError: an unknown backend or task, or negative threads.
        DataFormatError: a missing or unreadable file, one of another task (a detector, the
            other segmenter) or without the metadata of :func:`export_segmenter_onnx`; one line
            naming the file.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    _check_task(task)
    if num_threads < 0:
        raise ConfigError(f"num_threads: expected >= 0, got {num_threads}")
    source = Path(path)
    impl: _Backend
    if backend == "torch":
        if num_threads:
            torch.set_num_threads(int(num_threads))
        model, config = _load_torch_model(source, task)
        impl = _TorchBackend(model)
    else:
        session = ort_session(source, num_threads)
        raw = onnx_config(session, source, task)
        config = _config_from(source, raw)
        shape = session.get_inputs()[0].shape
        expected = network_input_size(config, task)
        if len(shape) != 4 or tuple(shape[2:]) != expected:
            raise DataFormatError(f"{source}: the graph takes {shape}, its config says (N, 3, "
                                  f"{expected[0]}, {expected[1]})")
        impl = _OnnxBackend(session)
    return StalkSegmenter(impl, config, task, backend, source)


def export_segmenter_onnx(checkpoint: str | os.PathLike[str], out_path: str | os.PathLike[str],
                          task: str = SNIP_SEGMENTER_TASK) -> Path:
    """Export a stalk segmenter checkpoint to one self-contained ``.onnx`` file.

    The graph (TorchScript exporter, opset :data:`ONNX_OPSET`) maps ``image``
    ``(N, 3, H, W)`` normalised float32, ``N`` dynamic and ``(H, W)`` fixed to the network input
    of ``task`` (:func:`network_input_size`), to ``logits`` ``(N, 2, H, W)``. Metadata:
    :data:`META_TASK` (``task``) and :data:`META_CONFIG` (the config as JSON), which
    :func:`load_stalk_segmenter` checks.

    Args:
        checkpoint: a checkpoint of :func:`train_snip_segmenter` of ``task``.
        out_path: the ``.onnx`` file (written atomically).
        task: ``SNIP_SEGMENTER_TASK`` or ``IMAGE_SEGMENTER_TASK``.

    Returns:
        ``out_path``.

    Raises:
        ConfigError: an unknown task.
        DataFormatError: not a checkpoint of ``task``, or the export failing.
    """
    import onnx

    _check_task(task)
    model, config = _load_torch_model(checkpoint, task)
    example = torch.zeros(1, 3, *network_input_size(config, task), dtype=torch.float32)
    target = Path(out_path)
    try:
        with atomic_path(target) as tmp:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the tracer warns about every shape it records
                torch.onnx.export(model, (example,), str(tmp), dynamo=False, opset_version=ONNX_OPSET,
                                  input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT],
                                  dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}})
            proto = onnx.load(str(tmp))
            for key, value in ((META_TASK, task), (META_CONFIG, json.dumps(config.model_dump(mode="json")))):
                entry = proto.metadata_props.add()
                entry.key, entry.value = key, value
            onnx.save_model(proto, str(tmp), save_as_external_data=False)
    except Exception as err:  # the exporter raises many types
        raise DataFormatError(f"{target}: ONNX export failed "
                              f"({type(err).__name__}: {str(err).strip().splitlines()[0][:200]})") from err
    return target


# ------------------------------------------------------------------------------------------
# Masks of an image's boxes
# ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SkippedSnip:
    """A box that got no mask.

    Attributes:
        box_index: its index in the boxes given.
        reason: one line (the box lies outside the image, or its snip is smaller than
            ``min_snip_px``).
    """

    box_index: int
    reason: str


def _check_boxes(boxes: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 4))
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DataFormatError(f"boxes: expected (K, 4) [u0, v0, u1, v1], got shape {arr.shape}")
    return arr


def _require_task(segmenter: StalkSegmenter, task: str, caller: str) -> None:
    if segmenter.task != task:
        raise ConfigError(f"{caller}: needs a {task} segmenter, got a {segmenter.task} one "
                          f"({segmenter.source})")


def _cut_all(image: NDArray[Any], boxes: NDArray[np.float64], pad_px: int, min_snip_px: int
             ) -> list[SnipMask | SkippedSnip]:
    out: list[SnipMask | SkippedSnip] = []
    for k, box in enumerate(boxes):
        try:
            crop, origin = cut_snip(image, box, pad_px)
            _check_snip_size(crop.shape, min_snip_px, f"box {k}")
        except DataFormatError as err:
            out.append(SkippedSnip(k, str(err)))
        else:
            out.append((crop, origin))
    return out


def segment_boxes(segmenter: StalkSegmenter, image: UInt8Array, boxes: ArrayLike, pad_px: int
                  ) -> list[SnipMask | SkippedSnip]:
    """Masks of an image's boxes with the per-snip FCN (Baweja et al. 2017 Sec. 3.3): each box
    is cut (:func:`cut_snip`), the snips are segmented in batches, each mask at its snip's size.

    Args:
        segmenter: a ``SNIP_SEGMENTER_TASK`` segmenter.
        image: ``(H, W, 3)`` uint8 RGB.
        boxes: ``(K, 4)`` ``[u0, v0, u1, v1]`` (px, pixel edges).
        pad_px: margin around each box (px; normally ``segmenter.config.pad_px``).

    Returns:
        per box, in order, ``(mask (h, w) uint8 0/1, (u0, v0) origin)``, or a
        :class:`SkippedSnip` with the reason (outside the image, or smaller than
        ``min_snip_px``) for the runner to list.

    Raises:
        ConfigError: a whole-image segmenter, or a bad ``pad_px``.
        DataFormatError: not an RGB image, or boxes that are not ``(K, 4)``.
    """
    _require_task(segmenter, SNIP_SEGMENTER_TASK, "segment_boxes")
    img = _check_rgb(image, "image")
    cut = _cut_all(img, _check_boxes(boxes), pad_px, segmenter.config.min_snip_px)
    snips = [item for item in cut if not isinstance(item, SkippedSnip)]
    masks = iter(segmenter([crop for crop, _ in snips]))
    return [item if isinstance(item, SkippedSnip) else (next(masks), item[1]) for item in cut]


def stalk_masks_from_image(segmenter: StalkSegmenter, image: UInt8Array, boxes: ArrayLike, pad_px: int
                           ) -> list[SnipMask | SkippedSnip]:
    """Masks of an image's boxes with the whole-image FCN (the comparison of Baweja et al. 2017
    Sec. 4.3): the network runs once on the whole image (resized to ``config.image_size``), its
    stalk probability is resized back bilinearly to the image and thresholded, and each box's
    crop of that mask is cut exactly as :func:`segment_boxes` cuts its snips.

    Args, Returns, Raises: as :func:`segment_boxes`, with an ``IMAGE_SEGMENTER_TASK`` segmenter.
    """
    _require_task(segmenter, IMAGE_SEGMENTER_TASK, "stalk_masks_from_image")
    img = _check_rgb(image, "image")
    mask = (segmenter.probabilities([img])[0] > PROBABILITY_THRESHOLD).astype(np.uint8)
    return _cut_all(mask, _check_boxes(boxes), pad_px, segmenter.config.min_snip_px)


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------

def _training_set(snips: Sequence[Any], masks: Sequence[Any], size: tuple[int, int], min_snip_px: int,
                  name: str) -> tuple[list[UInt8Array], list[UInt8Array]]:
    """Checked snips and masks, resized to the network input (bilinear / nearest)."""
    if len(snips) != len(masks):
        raise DataFormatError(f"{name}: expected one mask per snip, got {len(masks)} masks for "
                              f"{len(snips)} snips")
    images, targets = [], []
    for i, (snip, mask) in enumerate(zip(snips, masks, strict=True)):
        img = _check_rgb(snip, f"{name} snips[{i}]")
        _check_snip_size(img.shape, min_snip_px, f"{name} snips[{i}]")
        m = np.asarray(mask)
        if m.shape != img.shape[:2] or not (np.issubdtype(m.dtype, np.integer) or m.dtype == np.bool_):
            raise DataFormatError(f"{name} masks[{i}]: expected an integer {img.shape[0]}x{img.shape[1]} "
                                  f"(HxW) mask like its snip, got shape {m.shape} dtype {m.dtype}")
        if m.size and (int(m.min()) < 0 or int(m.max()) > STALK_CLASS):
            raise DataFormatError(f"{name} masks[{i}]: expected 0 (background) / 1 (stalk), got values "
                                  f"{sorted(int(v) for v in np.unique(m))[:5]}")
        images.append(resize_image(img, size))
        targets.append(resize_mask(m.astype(np.uint8), size))
    return images, targets


def _augment(image: UInt8Array, mask: UInt8Array, config: StalkSegmenterConfig,
             rng: np.random.Generator) -> tuple[UInt8Array, UInt8Array]:
    """Colour jitter, horizontal flip and a zoom about the centre, at the network input size."""
    if config.colour_jitter > 0:
        image = colour_jitter(image, rng, config.colour_jitter)
    if rng.random() < config.flip_prob:
        image, mask = image[:, ::-1], mask[:, ::-1]
    if config.scale_jitter > 0:
        s = rng.uniform(1.0 - config.scale_jitter, 1.0 + config.scale_jitter)
        h, w = mask.shape
        cu, cv = (w - 1) / 2.0, (h - 1) / 2.0  # pixel centres
        affine = np.array([[s, 0.0, (1.0 - s) * cu], [0.0, s, (1.0 - s) * cv]])
        # Replicated borders: zooming out extends the stalk and the background beyond the box,
        # as a looser box would show them.
        image = np.asarray(cv2.warpAffine(np.ascontiguousarray(image), affine, (w, h), flags=cv2.INTER_LINEAR,
                                          borderMode=cv2.BORDER_REPLICATE), dtype=np.uint8)
        mask = np.asarray(cv2.warpAffine(np.ascontiguousarray(mask), affine, (w, h), flags=cv2.INTER_NEAREST,
                                         borderMode=cv2.BORDER_REPLICATE), dtype=np.uint8)
    return np.ascontiguousarray(image), np.ascontiguousarray(mask)


def _class_weights(targets: list[UInt8Array]) -> torch.Tensor:
    counts = np.bincount(np.concatenate([t.ravel() for t in targets]), minlength=NUM_CLASSES)[:NUM_CLASSES]
    if counts.min() == 0:
        raise ConfigError("stalk_segmenter.class_balanced: the training masks have no "
                          f"{'stalk' if counts[STALK_CLASS] == 0 else 'background'} pixel to balance")
    return torch.tensor(counts.sum() / (NUM_CLASSES * counts), dtype=torch.float32)


def _batch(images: Sequence[UInt8Array]) -> torch.Tensor:
    """``(h, w, 3)`` uint8 snips at the network input size -> ``(N, 3, h, w)`` float32."""
    return torch.from_numpy(np.stack([normalize(im) for im in images]))


def _target_batch(masks: Sequence[UInt8Array]) -> torch.Tensor:
    """``(h, w)`` 0 / 1 masks -> ``(N, h, w)`` int64 class ids."""
    return torch.from_numpy(np.stack(masks).astype(np.int64))


def _validate(model: Any, images: list[UInt8Array], targets: list[UInt8Array], batch_size: int
              ) -> tuple[float, float]:
    """Mean cross-entropy and stalk IoU (NaN when neither truth nor prediction has stalk) in eval
    mode, at the network input size."""
    model.eval()
    loss, pixels, inter, union = 0.0, 0, 0, 0
    with torch.inference_mode():
        for first in range(0, len(images), batch_size):
            y = _target_batch(targets[first:first + batch_size])
            logits = model(_batch(images[first:first + batch_size]))
            loss += float(F.cross_entropy(logits, y, reduction="sum"))
            pixels += y.numel()
            pred, truth = logits.argmax(1) == STALK_CLASS, y == STALK_CLASS
            inter += int((pred & truth).sum())
            union += int((pred | truth).sum())
    model.train()
    return loss / pixels, inter / union if union else float("nan")


def _recalibrate_batchnorm(model: Any, images: list[UInt8Array], batch_size: int) -> None:
    """Re-estimate the BatchNorm running statistics with the final weights: the cumulative mean
    of the batch statistics of up to :data:`BN_RECALIBRATION_SNIPS` unaugmented training snips
    in batches of ``batch_size`` (as torch.optim.swa_utils.update_bn does)."""
    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return
    momenta = [m.momentum for m in norms]
    model.eval()
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches
        m.train()
    subset = images[:BN_RECALIBRATION_SNIPS]
    with torch.no_grad():
        for first in range(0, len(subset), batch_size):
            model(_batch(subset[first:first + batch_size]))
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.train()


def train_snip_segmenter(snips: Sequence[UInt8Array], masks: Sequence[UInt8Array],
                         config: StalkSegmenterConfig, out_path: str | os.PathLike[str],
                         task: str = SNIP_SEGMENTER_TASK, progress: Progress | None = None,
                         val_snips: Sequence[UInt8Array] | None = None,
                         val_masks: Sequence[UInt8Array] | None = None) -> dict[str, Any]:
    """Train the stalk FCN on labelled snips (or whole images) and write its checkpoint.

    Every snip is resized to the network input (:func:`network_input_size`: ``snip_size``, or
    ``image_size`` for ``IMAGE_SEGMENTER_TASK``; bilinear for the snip, nearest for its mask).
    Each epoch visits the snips in a shuffled order in batches of ``config.batch_size``, each
    augmented (colour jitter ``config.colour_jitter``, horizontal flip with ``config.flip_prob``,
    zoom about the centre by a factor in ``1 +- config.scale_jitter``); the loss is the
    cross-entropy over the two classes (weighted by the inverse class frequencies with
    ``config.class_balanced``), minimised by Adam (``config.lr``, cosine decay to 0 over all
    iterations or constant: ``config.lr_schedule``). The last epoch's weights are kept, with the
    BatchNorm running statistics re-estimated on the unaugmented training snips.
    Deterministic for a seed on one machine: the model is initialised after
    ``torch.manual_seed(config.seed)``, epoch ``e`` shuffles with a generator seeded
    ``seed + e`` and snip ``i`` of epoch ``e`` draws its augmentation from
    ``numpy.random.default_rng([seed, e, i])``.

    Args:
        snips: ``(h, w, 3)`` uint8 RGB training snips (sizes may differ; at least
            ``config.min_snip_px`` on each side).
        masks: per snip an ``(h, w)`` 0 / 1 mask (1: stalk).
        config: the segmenter config.
        out_path: the checkpoint (tagged ``task``; written atomically at the end).
        task: ``SNIP_SEGMENTER_TASK`` (per-snip FCN) or ``IMAGE_SEGMENTER_TASK`` (whole images).
        progress: called after every epoch with ``(epoch, epochs, loss)``.
        val_snips, val_masks: optional validation set, scored after every epoch (eval mode).

    Returns:
        ``{"history": [per-epoch dicts], "iterations": int, "checkpoint": str}``; each epoch
        dict has ``epoch``, ``loss`` (the mean training loss), ``lr`` (at the epoch's end),
        ``seconds`` and, with a validation set, ``val_loss`` and ``val_iou`` (stalk IoU at the
        network input size). The history is also in the checkpoint.

    Raises:
        ConfigError: an unknown task; ``class_balanced`` with a class absent from the masks.
        DataFormatError: bad snips or masks, mismatched lengths, or an empty training set.
    """
    size = network_input_size(config, task)
    images, targets = _training_set(snips, masks, size, config.min_snip_px, "training")
    if not images:
        raise DataFormatError("training: no snips")
    if (val_snips is None) != (val_masks is None):
        raise DataFormatError("validation: give both val_snips and val_masks, or neither")
    val_images, val_targets = _training_set(val_snips or [], val_masks or [], size, config.min_snip_px,
                                            "validation")

    torch.manual_seed(config.seed)
    model = build_stalk_segmenter(config)
    model.train()
    loss_fn = nn.CrossEntropyLoss(weight=_class_weights(targets) if config.class_balanced else None)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    n = len(images)
    iterations = config.epochs * math.ceil(n / config.batch_size)
    scheduler = (torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=iterations)
                 if config.lr_schedule == "cosine" else None)
    seed = config.seed % _SEED_MODULUS
    history: list[dict[str, float]] = []
    for epoch in range(config.epochs):
        t0 = time.perf_counter()
        order = torch.randperm(n, generator=torch.Generator().manual_seed(seed + epoch)).tolist()
        total = 0.0
        for first in range(0, n, config.batch_size):
            picked = order[first:first + config.batch_size]
            pairs = [_augment(images[i], targets[i], config, np.random.default_rng([seed, epoch, i]))
                     for i in picked]
            optimizer.zero_grad()
            loss = loss_fn(model(_batch([im for im, _ in pairs])), _target_batch([m for _, m in pairs]))
            loss.backward()
            optimizer.step()
            if scheduler is not None:
                scheduler.step()
            total += float(loss.detach()) * len(picked)
        record = {"epoch": float(epoch + 1), "loss": total / n, "lr": float(optimizer.param_groups[0]["lr"]),
                  "seconds": time.perf_counter() - t0}
        if val_images:
            record["val_loss"], record["val_iou"] = _validate(model, val_images, val_targets, config.batch_size)
        history.append(record)
        if progress is not None:
            progress(epoch + 1, config.epochs, record["loss"])
    _recalibrate_batchnorm(model, images, config.batch_size)
    target = save_checkpoint(out_path, task, config.model_dump(mode="json"), model.state_dict(), history,
                             meta={"input_size": list(size), "snips": n, "iterations": iterations})
    return {"history": history, "iterations": iterations, "checkpoint": str(target)}
