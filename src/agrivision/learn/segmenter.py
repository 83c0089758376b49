"""A trained segmentation model as one callable, and the segmentation runner.

:func:`load_segmenter` opens a torch checkpoint (``best.pt``) or an ONNX file (ONNX Runtime) and
returns a :class:`Segmenter` that maps ``(N, H, W, 3)`` uint8 images to ``(N, h, w)`` masks and
knows the size of the images the model was trained on. :class:`SegmentRunner` segments the
frames of a frame source (``agrivision segment``, the closed-loop experiment).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import AgrivisionError, ConfigError, DataFormatError
from agrivision.learn.data import check_image_size
from agrivision.sources.frames import Frame, FrameSource, SkippedFrame, frame_source

BACKENDS = ("torch", "onnx")


@dataclass(frozen=True)
class Segmenter:
    """A model file ready to segment.

    Attributes:
        segment: ``(N, H, W, 3) uint8`` images -> ``(N, h, w) uint8`` class masks.
        class_names: the name of each class id (torch checkpoints; None when unknown).
        probabilities: ``(N, H, W, 3) uint8`` images -> ``(N, C, h, w) float32`` softmax
            probabilities (torch checkpoints; None for ONNX files, which give labels only).
        image_size: ``(H, W)`` of the training images, or None when unknown.
        name: the model file (recorded in metrics and error messages).
    """

    segment: Callable[[NDArray[np.uint8]], NDArray[np.uint8]]
    image_size: tuple[int, int] | None
    name: str
    class_names: tuple[str, ...] | None = None
    probabilities: Callable[[NDArray[np.uint8]], NDArray[np.float32]] | None = None

    def __call__(self, images: NDArray[np.uint8]) -> NDArray[np.uint8]:
        return self.segment(images)


def load_segmenter(path: str | os.PathLike[str], backend: str | None = None) -> Segmenter:
    """A :class:`Segmenter` of a torch checkpoint or an ONNX file.

    Args:
        path: ``best.pt`` / ``last.pt`` (torch) or ``model.onnx``.
        backend: ``"torch"`` or ``"onnx"``; None chooses by the file suffix.

    Raises:
        ConfigError: an unknown backend.
        DataFormatError: the file is not a readable checkpoint / ONNX model.
    """
    p = Path(path)
    backend = backend or ("onnx" if p.suffix.lower() == ".onnx" else "torch")
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: expected torch or onnx, got '{backend}'")
    if backend == "onnx":
        from agrivision.learn.onnx import OnnxSegmenter

        onnx_model = OnnxSegmenter(p)
        return Segmenter(lambda batch: np.asarray(onnx_model(batch), dtype=np.uint8), onnx_model.image_size,
                         p.name)
    import torch

    from agrivision.learn.train import load_checkpoint, predict

    net, meta = load_checkpoint(p)
    cfg = meta["config"]

    def softmax(batch: NDArray[np.uint8]) -> NDArray[np.float32]:
        _, logits = predict(net, batch, input_size=cfg.input_size, return_logits=True)
        return np.asarray(torch.softmax(torch.from_numpy(logits), dim=1).numpy(), dtype=np.float32)

    return Segmenter(lambda batch: np.asarray(predict(net, batch, input_size=cfg.input_size), dtype=np.uint8),
                     cfg.image_size, p.name, tuple(meta["class_names"]), softmax)


@dataclass(frozen=True)
class FrameMask:
    """The mask of one frame."""

    index: int
    stamp_ns: int
    name: str
    mask: NDArray[np.uint8]


@dataclass
class SegmentRunner:
    """Iterate :meth:`run` over frames with an ``rgb`` image for :class:`FrameMask`.

    Args:
        config: the topics / sync sections build the source.
        segmenter: the model.
        resize: accept images of another size than the training images (resampled to the
            network input); otherwise such frames are skipped with the reason.
    """

    config: AgrivisionConfig
    segmenter: Segmenter
    resize: bool = False
    skipped: list[SkippedFrame] = field(default_factory=list)

    roles: tuple[str, ...] = ("rgb",)

    def source(self, path: str | os.PathLike[str]) -> FrameSource:
        """Images of a folder, or of the RGB topic of a bag / episode."""
        return frame_source(path, self.roles, self.config.topics, self.config.sync)

    def run(self, frames: Iterable[Frame], where: str = "") -> Iterator[FrameMask]:
        """Masks per frame; images of another size (without ``resize``) go to :attr:`skipped`."""
        self.skipped = []
        for frame in frames:
            try:
                image = frame.image("rgb")
                if image.ndim != 3 or image.shape[2] != 3:
                    raise DataFormatError(f"{where} ({frame.name}): expected an RGB image, got shape "
                                          f"{image.shape}")
                if not self.resize:
                    check_image_size(image.shape, self.segmenter.image_size,
                                     f"{where} ({frame.name}, {self.segmenter.name})")
                mask = self.segmenter(image[None])[0]
            except AgrivisionError as err:
                self.skipped.append(SkippedFrame(frame.index, frame.stamp_ns, frame.name,
                                                 " ".join(str(err).split())))
                continue
            yield FrameMask(frame.index, frame.stamp_ns, frame.name, mask)


__all__ = ["BACKENDS", "FrameMask", "Segmenter", "SegmentRunner", "load_segmenter"]
