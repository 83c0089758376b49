"""Stalk detection with Faster R-CNN on images rotated by 90 deg (Baweja et al. 2017 Sec. 3.2).

Baweja et al. 2017 fine-tune a VGG-16 Faster R-CNN on images rotated by 90 deg, so that the
upright, tall and thin stalks lie along the anchors' long side and get the tightest boxes
(fewer overlapping boxes for NMS to reject), with 2000 proposals and NMS at IoU 0.2. Ours are
torchvision's kept Faster R-CNN models (:data:`agrivision.config.STALK_DETECTORS`):
``fasterrcnn-resnet50-fpn`` (nearest to VGG-16 in accuracy) and ``fasterrcnn-mobilenetv3-fpn``
(speed), with two classes (background, stalk), the anchors, input scale and training of
:class:`agrivision.config.StalkDetectorConfig`.

Coordinates. Images are ``(H, W, 3)`` uint8 RGB, indexed ``[v, u]`` (row, column). Boxes are
``(K, 4)`` ``[u0, v0, u1, v1]`` in the pixel-edge convention: pixel ``(v, u)`` covers the
square ``[u, u + 1) x [v, v + 1)``, so a box covering columns ``u0 .. u1 - 1`` and rows
``v0 .. v1 - 1`` is ``[u0, v0, u1, v1]`` and its width is ``u1 - u0`` pixels (torchvision's
convention too). :func:`rotate_to_detector` turns an image 90 deg clockwise (``np.rot90(k=-1)``);
:func:`boxes_to_rotated` / :func:`boxes_from_rotated` move boxes into and out of that frame.

Anchors per FPN level. torchvision's ResNet50-FPN has 5 feature maps (strides 4, 8, 16, 32,
64), the MobileNetV3-FPN 3 (strides 32, 32, 64: its two returned stages both have stride 32),
and the RPN head shares one convolution over all levels, so every level must have the same
number of anchors. ``anchor_sizes`` (ascending) are mapped as follows
(:func:`anchor_sizes_per_level`): as many sizes as levels -- one per level, finest level
smallest (torchvision's ResNet50 layout); more sizes than levels -- level ``i`` gets the sliding
window ``sizes[i : i + n - L + 1]`` (the default 5 sizes on MobileNet's 3 maps: 32-128, 64-256,
128-512), so each level keeps the sizes nearest its stride; fewer sizes than levels -- every
level gets all sizes (torchvision's MobileNet layout). Every size is combined with every
``aspect_ratios`` entry (height / width in the rotated image). Anchor centres lie on the
feature map's grid, so with MobileNet a stalk should be at least about one stride (32 px) wide
at the network's input scale (``min_size`` / ``max_size``), or its best anchors overlap it
poorly and the RPN learns it slowly; ResNet50 has no such limit.

Inference. :class:`StalkDetector` (from :func:`load_detector`) rotates the image, runs the
network (torch, or the ONNX file from :func:`export_detector_onnx` on ONNX Runtime), then drops
detections scoring below the score threshold and rotates the boxes back, in the same Python code
for both backends. The network itself keeps every box (score floor 0): NMS and the top-k cut are
score-ordered, so thresholding afterwards gives the same boxes as thresholding inside, and a
caller may lower the threshold (e.g. for a precision-recall curve) without re-exporting.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from agrivision.config import StalkDetectorConfig
from agrivision.errors import ConfigError, DataFormatError
from agrivision.io.atomic import atomic_path
from agrivision.stalks.checkpoint import (
    DETECTOR_TASK,
    META_CONFIG,
    META_TASK,
    ONNX_OPSET,
    onnx_config,
    ort_session,
    read_checkpoint,
    save_checkpoint,
)
from agrivision.stalks.measure import Detections

#: Classes of the detector: torchvision's label 0 is the background, 1 a stalk.
NUM_CLASSES = 2
STALK_LABEL = 1
#: Feature maps of torchvision's FPN backbones: ResNet50 returns C2..C5 plus a max-pooled level
#: (strides 4 .. 64), MobileNetV3-Large its last two stages plus a max-pooled level (32, 32, 64).
FPN_LEVELS: dict[str, int] = {"fasterrcnn-resnet50-fpn": 5, "fasterrcnn-mobilenetv3-fpn": 3}
#: In-network score floor of :class:`StalkDetector` and the ONNX graph: keep every box and apply
#: the score threshold in Python (equivalent, since NMS and top-k are score-ordered).
NETWORK_SCORE_FLOOR = 0.0
#: Warm-up starts at this fraction of the learning rate (torchvision's detection reference).
WARMUP_START_FACTOR = 0.001
#: The cosine decay ends at this fraction of the learning rate, not 0, so the last iterations
#: still learn.
COSINE_END_FACTOR = 0.01
#: Gradient-norm clip: detectors trained from scratch see loss spikes in their first
#: iterations, before the BatchNorm statistics settle; clipping keeps one spike from diverging.
GRAD_CLIP_NORM = 10.0
#: Training images (at most) whose backbone statistics re-estimate the BatchNorm running
#: statistics after training. Trained from scratch, the weights move fast and the running
#: averages (momentum 0.1) lag them, so a model that detects in training mode misses in eval
#: mode; a pass over the final weights fixes that (as torch.optim.swa_utils.update_bn does).
BN_RECALIBRATION_IMAGES = 256
#: IoU at which a detection counts as finding a true box in the validation scores (PASCAL VOC).
VAL_MATCH_IOU = 0.5
#: Names of the ONNX graph's input and outputs (the outputs in the order of torchvision's
#: detection dict, which the exporter flattens).
ONNX_INPUT = "image"
ONNX_OUTPUTS = ("boxes", "labels", "scores")
#: ``(H, W)`` of the example image the ONNX graph is traced with; the graph takes any size.
ONNX_EXAMPLE_HW = (160, 128)
#: Image backends of :func:`load_detector`.
BACKENDS = ("torch", "onnx")

Progress = Callable[[int, int, float], None]
FloatArray = NDArray[np.floating[Any]]

__all__ = ["BACKENDS", "Detections", "StalkDetector", "anchor_sizes_per_level", "boxes_from_rotated",
           "boxes_to_rotated", "build_detector", "export_detector_onnx", "load_detector",
           "rotate_to_detector", "train_detector"]


# ------------------------------------------------------------------------------------------
# Rotation
# ------------------------------------------------------------------------------------------

def _check_image(image: Any, name: str = "image") -> NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise DataFormatError(f"{name}: expected an (H, W, 3) uint8 RGB image, got shape "
                              f"{arr.shape} dtype {arr.dtype}")
    return arr


def _check_boxes(boxes: Any, name: str = "boxes") -> NDArray[np.float64]:
    try:
        arr = np.asarray(boxes, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise DataFormatError(f"{name}: expected (K, 4) [u0, v0, u1, v1] boxes, "
                              f"got {type(boxes).__name__}") from err
    if arr.size == 0:
        return np.zeros((0, 4), np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4 or not np.all(np.isfinite(arr)):
        raise DataFormatError(f"{name}: expected (K, 4) finite [u0, v0, u1, v1] boxes, got shape {arr.shape}")
    return arr


def rotate_to_detector(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Rotate an image 90 deg clockwise, the frame the detector sees (Baweja et al. 2017).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.

    Returns:
        ``(W, H, 3)`` uint8, contiguous: pixel ``[v, u]`` of the image is pixel
        ``[u, H - 1 - v]`` of the result (``np.rot90(image, k=-1)``); an upright stalk lies
        horizontally.

    Raises:
        DataFormatError: not an ``(H, W, 3)`` uint8 image.
    """
    return np.ascontiguousarray(np.rot90(_check_image(image), k=-1))


def boxes_to_rotated(boxes: FloatArray, image_hw: tuple[int, int]) -> NDArray[np.float64]:
    """Boxes of an image -> the same boxes in :func:`rotate_to_detector`'s frame.

    Args:
        boxes: ``(K, 4)`` ``[u0, v0, u1, v1]`` (px, pixel-edge convention, module docstring).
        image_hw: ``(H, W)`` of the unrotated image.

    Returns:
        ``(K, 4)`` float64 ``[H - v1, u0, H - v0, u1]``. Exact inverse of
        :func:`boxes_from_rotated` for integer coordinates (and any that float64 subtracts from
        ``H`` without rounding); otherwise to within one rounding of ``H`` (~1e-13 px).
    """
    b = _check_boxes(boxes)
    h = float(image_hw[0])
    return np.stack([h - b[:, 3], b[:, 0], h - b[:, 1], b[:, 2]], axis=1)


def boxes_from_rotated(boxes: FloatArray, image_hw: tuple[int, int]) -> NDArray[np.float64]:
    """Boxes in :func:`rotate_to_detector`'s frame -> the same boxes in the unrotated image.

    Args:
        boxes: ``(K, 4)`` ``[x0, y0, x1, y1]`` in the rotated image (px, pixel-edge convention).
        image_hw: ``(H, W)`` of the *unrotated* image (as for :func:`boxes_to_rotated`).

    Returns:
        ``(K, 4)`` float64 ``[y0, H - x1, y1, H - x0]``.
    """
    b = _check_boxes(boxes)
    h = float(image_hw[0])
    return np.stack([b[:, 1], h - b[:, 2], b[:, 3], h - b[:, 0]], axis=1)


# ------------------------------------------------------------------------------------------
# Model
# ------------------------------------------------------------------------------------------

def anchor_sizes_per_level(sizes: Sequence[int], levels: int) -> tuple[tuple[int, ...], ...]:
    """Map anchor sizes onto ``levels`` FPN feature maps, the same number on each (module
    docstring: one per level, a sliding window when there are more, all when there are fewer).

    Args:
        sizes: anchor sizes (px, in the network input), any order.
        levels: number of feature maps, finest first.

    Returns:
        ``levels`` tuples of sizes, ascending.
    """
    ordered = tuple(sorted(int(s) for s in sizes))
    n = len(ordered)
    if n < levels:
        return (ordered,) * levels
    width = n - levels + 1
    return tuple(ordered[i:i + width] for i in range(levels))


def build_detector(config: StalkDetectorConfig) -> Any:
    """A torchvision Faster R-CNN for ``config`` (training mode, as torchvision builds it).

    ``weights=None, weights_backbone=None`` (random init, trainable BatchNorm) unless
    ``config.pretrained``, which loads torchvision's ImageNet backbone weights
    (``ResNet50_Weights.IMAGENET1K_V1`` / ``MobileNet_V3_Large_Weights.IMAGENET1K_V1``; a
    download, then frozen BatchNorm as torchvision does). The RPN anchor generator and head are
    replaced by ones built from ``config.anchor_sizes`` (:func:`anchor_sizes_per_level`) and
    ``config.aspect_ratios``. Test-time proposals: ``config.proposals`` per level before the RPN
    NMS (torchvision's pre-NMS cut is per level, so at least ``proposals`` in all) and
    ``config.proposals`` per image after it (Baweja et al. 2017: 2000).

    Args:
        config: the detector config.

    Returns:
        ``torchvision.models.detection.FasterRCNN`` taking a list of ``(3, H, W)`` float images
        in [0, 1]; it rescales them to ``config.min_size`` / ``config.max_size`` and returns
        boxes in the coordinates of its input.
    """
    from torchvision.models import MobileNet_V3_Large_Weights, ResNet50_Weights
    from torchvision.models.detection import fasterrcnn_mobilenet_v3_large_fpn, fasterrcnn_resnet50_fpn
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.rpn import RPNHead

    kwargs: dict[str, Any] = {
        "min_size": config.min_size, "max_size": config.max_size,
        "box_nms_thresh": config.nms_iou, "box_score_thresh": config.score_threshold,
        "box_detections_per_img": config.max_detections,
        "box_batch_size_per_image": config.box_rois_per_image,
        "rpn_batch_size_per_image": config.rpn_anchors_per_image,
        "rpn_fg_iou_thresh": config.rpn_positive_iou,
        "rpn_pre_nms_top_n_test": config.proposals, "rpn_post_nms_top_n_test": config.proposals,
    }
    if config.model == "fasterrcnn-resnet50-fpn":
        backbone_weights: Any = ResNet50_Weights.IMAGENET1K_V1 if config.pretrained else None
        model = fasterrcnn_resnet50_fpn(weights=None, weights_backbone=backbone_weights,
                                        num_classes=NUM_CLASSES, **kwargs)
    elif config.model == "fasterrcnn-mobilenetv3-fpn":
        backbone_weights = MobileNet_V3_Large_Weights.IMAGENET1K_V1 if config.pretrained else None
        model = fasterrcnn_mobilenet_v3_large_fpn(weights=None, weights_backbone=backbone_weights,
                                                  num_classes=NUM_CLASSES, **kwargs)
    else:  # the config validator only lets known names through
        raise ConfigError(f"stalk_detector.model: unknown detector {config.model!r}")
    levels = FPN_LEVELS[config.model]
    sizes = anchor_sizes_per_level(config.anchor_sizes, levels)
    ratios = (tuple(float(r) for r in config.aspect_ratios),) * levels
    generator = AnchorGenerator(sizes, ratios)
    model.rpn.anchor_generator = generator
    model.rpn.head = RPNHead(model.backbone.out_channels, generator.num_anchors_per_location()[0])
    return model


# ------------------------------------------------------------------------------------------
# Detections and the shared pre/post-processing
# ------------------------------------------------------------------------------------------

def _network_input(image: NDArray[np.uint8], rotate: bool) -> NDArray[np.float32]:
    """``(H, W, 3)`` uint8 -> ``(3, W, H)`` (rotated) or ``(3, H, W)`` float32 in [0, 1]."""
    arr = rotate_to_detector(image) if rotate else _check_image(image)
    return np.ascontiguousarray(arr.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)


def _finish(boxes: FloatArray, scores: FloatArray, image_hw: tuple[int, int], rotate: bool,
            score_threshold: float) -> Detections:
    """Network output (in the network's input frame) -> :class:`Detections` of the image."""
    scores = np.asarray(scores, np.float32).reshape(-1)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    keep = scores >= score_threshold
    boxes, scores = boxes[keep], scores[keep]
    if rotate:
        boxes = boxes_from_rotated(boxes, image_hw)
    return Detections(boxes=boxes.astype(np.float32), scores=scores)


class _Backend(Protocol):
    def run(self, inputs: list[NDArray[np.float32]]) -> list[tuple[FloatArray, FloatArray]]:
        """``(3, H, W)`` float inputs -> per image ``(boxes (K, 4), scores (K,))``."""


class _TorchBackend:
    def __init__(self, model: Any) -> None:
        self.model = model.eval()
        # Every box leaves the network; the threshold is applied in Python (module docstring).
        self.model.roi_heads.score_thresh = NETWORK_SCORE_FLOOR

    def run(self, inputs: list[NDArray[np.float32]]) -> list[tuple[FloatArray, FloatArray]]:
        import torch

        with torch.inference_mode():
            outs = self.model([torch.from_numpy(x) for x in inputs])
        return [(o["boxes"].numpy(), o["scores"].numpy()) for o in outs]


class _OnnxBackend:
    def __init__(self, session: Any) -> None:
        self.session = session

    def run(self, inputs: list[NDArray[np.float32]]) -> list[tuple[FloatArray, FloatArray]]:
        results = []
        for x in inputs:  # the graph takes one image
            boxes, scores = self.session.run(["boxes", "scores"], {ONNX_INPUT: x})
            results.append((boxes, scores))
        return results


class StalkDetector:
    """A trained stalk detector (build it with :func:`load_detector`).

    Attributes:
        config: the detector's config.
        backend: ``"torch"`` or ``"onnx"``.
        score_threshold: detections scoring below this are dropped.
        source: the checkpoint or ONNX file.
    """

    def __init__(self, backend: _Backend, config: StalkDetectorConfig, backend_name: str,
                 score_threshold: float, source: Path) -> None:
        self._backend = backend
        self.config = config
        self.backend = backend_name
        self.score_threshold = float(score_threshold)
        self.source = source

    def __call__(self, image: NDArray[np.uint8]) -> Detections:
        """Detect the stalks of one image.

        Args:
            image: ``(H, W, 3)`` uint8 RGB.

        Returns:
            :class:`Detections` in the image's coordinates.

        Raises:
            DataFormatError: not an ``(H, W, 3)`` uint8 image.
        """
        return self.batch([image])[0]

    def batch(self, images: Sequence[NDArray[np.uint8]]) -> list[Detections]:
        """Detect the stalks of several images (the torch backend runs them as one batch, padded
        to a common size; the ONNX graph one at a time).

        Args:
            images: ``(H, W, 3)`` uint8 RGB images, any sizes.

        Returns:
            one :class:`Detections` per image.

        Raises:
            DataFormatError: an image that is not ``(H, W, 3)`` uint8 (named by its index).
        """
        checked = [_check_image(im, f"images[{i}]") for i, im in enumerate(images)]
        if not checked:
            return []
        rotate = self.config.rotate
        outs = self._backend.run([_network_input(im, rotate) for im in checked])
        return [_finish(b, s, (im.shape[0], im.shape[1]), rotate, self.score_threshold)
                for (b, s), im in zip(outs, checked, strict=True)]


def _config_from(source: Path, raw: Any) -> StalkDetectorConfig:
    try:
        return StalkDetectorConfig.model_validate(raw)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "config"
        raise DataFormatError(f"{source}: bad detector config ({where}: {first['msg']})") from err


def _load_torch_model(path: str | os.PathLike[str]) -> tuple[Any, StalkDetectorConfig, dict[str, Any]]:
    source = Path(path)
    ckpt = read_checkpoint(source, DETECTOR_TASK)
    config = _config_from(source, ckpt["config"])
    model = build_detector(config)
    try:
        model.load_state_dict(ckpt["model_state"])
    except (RuntimeError, KeyError, TypeError) as err:
        raise DataFormatError(f"{source}: weights do not fit a {config.model} detector "
                              f"({str(err).splitlines()[0]})") from err
    return model.eval(), config, ckpt


def load_detector(path: str | os.PathLike[str], backend: str = "torch", num_threads: int = 0,
                  score_threshold: float | None = None) -> StalkDetector:
    """Load a detector for inference.

    Args:
        path: a checkpoint from :func:`train_detector` (``backend="torch"``) or an ``.onnx``
            file from :func:`export_detector_onnx` (``backend="onnx"``).
        backend: ``"torch"`` or ``"onnx"`` (ONNX Runtime on the CPU, all graph optimisations).
        num_threads: intra-op threads (0: the library's default). For torch this sets
            ``torch.set_num_threads``, which is process-wide.
        score_threshold: override of the config's ``score_threshold`` (e.g. 0 for a
            precision-recall curve).

    Returns:
        a :class:`StalkDetector`.

    Raises:
        ConfigError: unknown backend, negative threads or a threshold outside [0, 1].
        DataFormatError: a missing or unreadable file, or one that is not a stalk detector
            (the message names the file and what it holds).
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    if num_threads < 0:
        raise ConfigError(f"num_threads: expected >= 0, got {num_threads}")
    if score_threshold is not None and not 0.0 <= score_threshold <= 1.0:
        raise ConfigError(f"score_threshold: expected a value in [0, 1], got {score_threshold}")
    source = Path(path)
    impl: _Backend
    if backend == "torch":
        if num_threads:
            import torch

            torch.set_num_threads(int(num_threads))
        model, config, _ = _load_torch_model(source)
        impl = _TorchBackend(model)
    else:
        session = ort_session(source, num_threads)
        raw = onnx_config(session, source, DETECTOR_TASK)
        config = _config_from(source, raw)
        impl = _OnnxBackend(session)
    threshold = config.score_threshold if score_threshold is None else score_threshold
    return StalkDetector(impl, config, backend, threshold, source)


def export_detector_onnx(checkpoint: str | os.PathLike[str], out_path: str | os.PathLike[str]) -> Path:
    """Export a detector checkpoint to one self-contained ``.onnx`` file.

    The graph (TorchScript exporter, opset :data:`ONNX_OPSET`) takes one ``(3, H, W)`` float32
    image in [0, 1] named ``image`` with dynamic ``H, W`` -- already rotated, as
    :class:`StalkDetector` feeds it -- and returns ``boxes`` ``(K, 4)`` float32 in its input's
    coordinates, ``labels`` ``(K,)`` int64 and ``scores`` ``(K,)`` float32, with every box kept
    (score floor 0). Metadata: :data:`META_TASK` (the detector task) and :data:`META_CONFIG` (the config as
    JSON), which :func:`load_detector` reads.

    Args:
        checkpoint: a checkpoint from :func:`train_detector`.
        out_path: the ``.onnx`` file (written atomically).

    Returns:
        ``out_path``.

    Raises:
        DataFormatError: not a detector checkpoint, or the export failing.
    """
    import onnx
    import torch

    model, config, _ = _load_torch_model(checkpoint)
    model.roi_heads.score_thresh = NETWORK_SCORE_FLOOR
    # A fixed textured example: the trace follows the data-dependent paths of a real image.
    example = torch.from_numpy(
        np.random.default_rng(0).random((3, *ONNX_EXAMPLE_HW), dtype=np.float32))
    target = Path(out_path)
    try:
        with atomic_path(target) as tmp:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the tracer warns about every shape it records
                torch.onnx.export(model, ([example],), str(tmp), dynamo=False, opset_version=ONNX_OPSET,
                                  input_names=[ONNX_INPUT], output_names=list(ONNX_OUTPUTS),
                                  dynamic_axes={ONNX_INPUT: {1: "height", 2: "width"},
                                                **{name: {0: "detections"} for name in ONNX_OUTPUTS}})
            proto = onnx.load(str(tmp))
            for key, value in ((META_TASK, DETECTOR_TASK),
                               (META_CONFIG, json.dumps(config.model_dump(mode="json")))):
                entry = proto.metadata_props.add()
                entry.key, entry.value = key, value
            onnx.save_model(proto, str(tmp), save_as_external_data=False)
    except Exception as err:  # the exporter raises many types
        raise DataFormatError(f"{target}: ONNX export failed "
                              f"({type(err).__name__}: {str(err).strip().splitlines()[0][:200]})") from err
    return target


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------

def _check_training_set(images: Sequence[Any], boxes: Sequence[Any], name: str
                        ) -> tuple[list[NDArray[np.uint8]], list[NDArray[np.float64]]]:
    """Validated images and their boxes, clipped to the image (labels drawn a little past the
    frame are common); a box with no area inside its image is an error."""
    if len(images) != len(boxes):
        raise DataFormatError(f"{name}: {len(images)} images but {len(boxes)} box arrays")
    imgs, bxs = [], []
    for i, (im, bx) in enumerate(zip(images, boxes, strict=True)):
        arr = _check_image(im, f"{name} images[{i}]")
        b = _check_boxes(bx, f"{name} boxes[{i}]").copy()
        h, w = arr.shape[:2]
        b[:, 0::2] = np.clip(b[:, 0::2], 0.0, w)
        b[:, 1::2] = np.clip(b[:, 1::2], 0.0, h)
        bad = (b[:, 2] <= b[:, 0]) | (b[:, 3] <= b[:, 1])
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise DataFormatError(f"{name} boxes[{i}][{k}]: expected u0 < u1 and v0 < v1 inside the "
                                  f"{w}x{h} image, got {np.asarray(bx)[k].tolist()}")
        imgs.append(arr)
        bxs.append(b)
    return imgs, bxs


def _augment(image: NDArray[np.uint8], boxes: NDArray[np.float64], config: StalkDetectorConfig,
             rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """Horizontal flip (in the unrotated image, so stalks stay upright) and colour jitter.

    Args:
        image: ``(H, W, 3)`` uint8; boxes: ``(K, 4)`` px.

    Returns:
        the augmented image and boxes.
    """
    w = image.shape[1]
    if rng.random() < config.flip_prob:
        image = image[:, ::-1]
        boxes = np.stack([w - boxes[:, 2], boxes[:, 1], w - boxes[:, 0], boxes[:, 3]], axis=1)
    j = config.colour_jitter
    if j > 0.0:
        brightness, contrast, saturation = rng.uniform(1.0 - j, 1.0 + j, size=3)
        x = image.astype(np.float32) * np.float32(brightness)
        x = (x - x.mean()) * np.float32(contrast) + x.mean()
        grey = x.mean(axis=2, keepdims=True)
        x = grey + (x - grey) * np.float32(saturation)
        image = np.clip(x + 0.5, 0.0, 255.0).astype(np.uint8)
    return np.ascontiguousarray(image), boxes


def _target(boxes: NDArray[np.float64], image_hw: tuple[int, int], rotate: bool) -> dict[str, Any]:
    import torch

    b = boxes_to_rotated(boxes, image_hw) if rotate else boxes
    return {"boxes": torch.as_tensor(b, dtype=torch.float32).reshape(-1, 4),
            "labels": torch.full((b.shape[0],), STALK_LABEL, dtype=torch.int64)}


def _lr_factor(iteration: int, total: int, warmup: int) -> float:
    """Learning-rate multiplier at 0-based ``iteration``: linear warm-up from
    :data:`WARMUP_START_FACTOR`, then a cosine decay to :data:`COSINE_END_FACTOR`."""
    if iteration < warmup:
        return WARMUP_START_FACTOR + (1.0 - WARMUP_START_FACTOR) * iteration / warmup
    span = max(total - warmup, 1)
    t = min((iteration - warmup) / span, 1.0)
    return COSINE_END_FACTOR + (1.0 - COSINE_END_FACTOR) * 0.5 * (1.0 + math.cos(math.pi * t))


def _val_scores(model: Any, images: list[NDArray[np.uint8]], boxes: list[NDArray[np.float64]],
                config: StalkDetectorConfig) -> dict[str, float]:
    """Recall, precision and F1 at IoU :data:`VAL_MATCH_IOU` (greedy by score, each true box
    matched once) of the detections at ``config.score_threshold``."""
    import torch
    from torchvision.ops import box_iou

    model.eval()
    tp = n_det = n_true = 0
    with torch.inference_mode():
        for im, truth in zip(images, boxes, strict=True):
            x = torch.from_numpy(_network_input(im, config.rotate))
            out = model([x])[0]
            det = _finish(out["boxes"].numpy(), out["scores"].numpy(), (im.shape[0], im.shape[1]),
                          config.rotate, config.score_threshold)
            n_det += len(det)
            n_true += truth.shape[0]
            if len(det) and truth.shape[0]:
                iou = box_iou(torch.from_numpy(det.boxes.astype(np.float64)), torch.from_numpy(truth)).numpy()
                free = np.ones(truth.shape[0], bool)
                for row in iou:  # detections come highest score first
                    cand = np.where(free, row, -1.0)
                    k = int(np.argmax(cand))
                    if cand[k] >= VAL_MATCH_IOU:
                        free[k] = False
                        tp += 1
    model.train()
    recall = tp / n_true if n_true else 1.0
    precision = tp / n_det if n_det else 1.0
    f1 = 2 * recall * precision / (recall + precision) if recall + precision else 0.0
    return {"val_recall": recall, "val_precision": precision, "val_f1": f1}


def _recalibrate_batchnorm(model: Any, images: list[NDArray[np.uint8]], config: StalkDetectorConfig) -> None:
    """Re-estimate the backbone's BatchNorm running statistics with the final weights: the
    cumulative mean of the batch statistics of up to :data:`BN_RECALIBRATION_IMAGES` unaugmented
    training images, in batches of ``config.batch_size`` (what training normalised with). A
    no-op for frozen BatchNorm (pretrained backbones)."""
    import torch

    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms:
        return
    model.eval()
    momenta = [m.momentum for m in norms]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches
        m.train()
    subset = images[:BN_RECALIBRATION_IMAGES]
    with torch.no_grad():
        for first in range(0, len(subset), config.batch_size):
            batch = [torch.from_numpy(_network_input(im, config.rotate))
                     for im in subset[first:first + config.batch_size]]
            image_list, _ = model.transform(batch)
            model.backbone(image_list.tensors)
    for m, momentum in zip(norms, momenta, strict=True):
        m.momentum = momentum
    model.train()


def train_detector(images: Sequence[NDArray[np.uint8]], boxes: Sequence[FloatArray],
                   config: StalkDetectorConfig, out_path: str | os.PathLike[str],
                   progress: Progress | None = None,
                   val_images: Sequence[NDArray[np.uint8]] | None = None,
                   val_boxes: Sequence[FloatArray] | None = None) -> dict[str, Any]:
    """Train a stalk detector from scratch (or from ImageNet backbone weights with
    ``config.pretrained``) and write its checkpoint.

    SGD (``config.lr``, ``momentum``, ``weight_decay``) over ``config.epochs`` epochs of
    ``config.batch_size`` images, a linear warm-up of ``config.warmup_iterations`` iterations
    then a cosine decay; gradient norm clipped at :data:`GRAD_CLIP_NORM`. Each image is flipped
    horizontally with ``config.flip_prob`` and colour-jittered by ``config.colour_jitter``, then
    rotated (``config.rotate``); the network rescales it to ``min_size`` / ``max_size``.
    Deterministic for a seed on one machine: the model is initialised after
    ``torch.manual_seed(config.seed)``, shuffling and augmentation draw from
    ``numpy.random.default_rng(config.seed)``. The last iteration's weights are kept, with the
    BatchNorm running statistics re-estimated for them on the training images
    (:data:`BN_RECALIBRATION_IMAGES`; also before each validation).

    Args:
        images: ``(H, W, 3)`` uint8 RGB training images (sizes may differ).
        boxes: per image ``(K, 4)`` ``[u0, v0, u1, v1]`` stalk boxes (px, pixel edges, unrotated
            image); ``K = 0`` is allowed (an image without stalks teaches the background).
        config: the detector config.
        out_path: the checkpoint (task ``DETECTOR_TASK``; written atomically at the end).
        progress: called after every iteration with ``(iteration, iterations, loss)``
            (1-based iteration, total iterations, that iteration's summed loss).
        val_images, val_boxes: optional validation set, scored after every epoch.

    Returns:
        ``{"history": [per-epoch dicts], "iterations": int, "seconds_per_iteration": float,
        "checkpoint": str}``; each epoch dict has ``epoch``, ``loss`` and the four torchvision
        loss terms (means over the epoch), ``lr`` (at the epoch's end), ``seconds`` and, with a
        validation set, ``val_recall``, ``val_precision``, ``val_f1``. The history is also in the
        checkpoint.

    Raises:
        DataFormatError: bad images or boxes, mismatched lengths, or an empty training set.
    """
    import torch

    imgs, bxs = _check_training_set(images, boxes, "training")
    if not imgs:
        raise DataFormatError("training: no images")
    if (val_images is None) != (val_boxes is None):
        raise DataFormatError("validation: give both val_images and val_boxes, or neither")
    val_imgs, val_bxs = _check_training_set(val_images or [], val_boxes or [], "validation")

    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model = build_detector(config)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.SGD(params, lr=config.lr, momentum=config.momentum,
                                weight_decay=config.weight_decay)
    per_epoch = math.ceil(len(imgs) / config.batch_size)
    total = config.epochs * per_epoch
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda it: _lr_factor(it, total, config.warmup_iterations))

    history: list[dict[str, float]] = []
    iteration = 0
    train_seconds = 0.0  # in the iterations only (no validation, no BatchNorm pass)
    for epoch in range(1, config.epochs + 1):
        epoch_start = time.perf_counter()
        sums: dict[str, float] = {}
        order = rng.permutation(len(imgs))
        for first in range(0, len(order), config.batch_size):
            inputs, targets = [], []
            for idx in order[first:first + config.batch_size]:
                im, bx = _augment(imgs[idx], bxs[idx], config, rng)
                inputs.append(torch.from_numpy(_network_input(im, config.rotate)))
                targets.append(_target(bx, (im.shape[0], im.shape[1]), config.rotate))
            losses = model(inputs, targets)
            loss = sum(losses.values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, GRAD_CLIP_NORM))
            optimizer.step()
            scheduler.step()
            iteration += 1
            value = float(loss.detach())
            sums["loss"] = sums.get("loss", 0.0) + value
            sums["grad_norm"] = sums.get("grad_norm", 0.0) + grad_norm
            for key, term in losses.items():
                sums[key] = sums.get(key, 0.0) + float(term.detach())
            if progress is not None:
                progress(iteration, total, value)
        record: dict[str, float] = {"epoch": float(epoch)}
        record.update({k: v / per_epoch for k, v in sums.items()})
        record["lr"] = float(optimizer.param_groups[0]["lr"])
        train_seconds += time.perf_counter() - epoch_start
        if val_imgs:
            _recalibrate_batchnorm(model, imgs, config)
            record.update(_val_scores(model, val_imgs, val_bxs, config))
        record["seconds"] = time.perf_counter() - epoch_start
        history.append(record)
    seconds_per_iteration = train_seconds / max(iteration, 1)
    if not val_imgs:  # with a validation set the last epoch did it
        _recalibrate_batchnorm(model, imgs, config)

    target = save_checkpoint(out_path, DETECTOR_TASK, config.model_dump(mode="json"), model.state_dict(),
                             history, meta={"iterations": iteration, "train_images": len(imgs),
                                            "seconds_per_iteration": seconds_per_iteration})
    return {"history": history, "iterations": iteration, "seconds_per_iteration": seconds_per_iteration,
            "checkpoint": str(target)}
