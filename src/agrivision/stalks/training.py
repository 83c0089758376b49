"""Training sets of the StalkNet networks from simulated stalk-field episodes (their exact truth).

* detector: left images and the boxes of the stalks visible in them (tillers are not stalks:
  the paper's counting trouble, left for the detector to learn to ignore). Baweja et al. 2017
  trained on 400 images with about 2000 boxes;
* snip segmenter: about 100 snips (the paper's figure), each a stalk's box columns over a window
  of rows at a random height, with that stalk's exact mask (neighbours and leaves background);
* whole-image segmenter (the paper's comparison): whole left images with every stalk's pixels.

Images come through the frame source (the bag's left topic), truth from
:func:`agrivision.sim.stalkfield.read_stalk_truth`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agrivision.classes import STALK
from agrivision.config import AgrivisionConfig
from agrivision.errors import DataFormatError
from agrivision.io.episode import CLASS_DIR, INSTANCE_DIR, truth_mask_path
from agrivision.io.masks import read_label_png16, read_mask_png
from agrivision.sim.stalkfield import StalkTruth, read_stalk_truth
from agrivision.sources.frames import frame_source

#: A stalk box counts as a detection target when this many of its pixels are visible (a sliver
#: behind leaves is not something a person would box either).
MIN_BOX_PIXELS = 150
#: Snip windows are this many rows tall, at most (the measuring band at 0.8 m is ~240 rows at
#: 2000 px focal length); at least :data:`MIN_SNIP_ROWS`.
MAX_SNIP_ROWS, MIN_SNIP_ROWS = 300, 40
#: A snip must show this many pixels of its stalk.
MIN_SNIP_STALK_PX = 60


@dataclass(frozen=True)
class EpisodeFrame:
    """One left image of an episode with its truth."""

    episode: str
    index: int
    image: NDArray[np.uint8]
    boxes: NDArray[np.float32]
    ids: NDArray[np.int64]


def episode_frames(episode: str | os.PathLike[str], config: AgrivisionConfig | None = None,
                   truth: StalkTruth | None = None) -> Iterator[EpisodeFrame]:
    """The left images of ``episode`` with the boxes of their visible stalks."""
    config = config or AgrivisionConfig()
    truth = truth or read_stalk_truth(episode)
    source = frame_source(episode, ["rgb"], config.topics, config.sync)
    for frame in source:
        if frame.index >= truth.frames:
            raise DataFormatError(f"{episode}: frame {frame.index} has no truth (the truth holds "
                                  f"{truth.frames} frames)")
        boxes = truth.frame_boxes(frame.index).stalks
        keep = boxes.pixels >= MIN_BOX_PIXELS
        yield EpisodeFrame(str(episode), frame.index, frame.image("rgb"), boxes.boxes[keep].astype(np.float32),
                           boxes.ids[keep].astype(np.int64))


def detector_set(episodes: Sequence[str | os.PathLike[str]], max_images: int | None = None,
                 config: AgrivisionConfig | None = None
                 ) -> tuple[list[NDArray[np.uint8]], list[NDArray[np.float32]]]:
    """Left images and their stalk boxes from ``episodes`` (at most ``max_images``, evenly spread)."""
    frames = [f for e in episodes for f in episode_frames(e, config)]
    if max_images is not None and len(frames) > max_images:
        pick = np.linspace(0, len(frames) - 1, max_images).round().astype(int)
        frames = [frames[k] for k in pick]
    return [f.image for f in frames], [f.boxes for f in frames]


def snip_set(episodes: Sequence[str | os.PathLike[str]], n_snips: int, pad_px: int, seed: int = 0,
             config: AgrivisionConfig | None = None
             ) -> tuple[list[NDArray[np.uint8]], list[NDArray[np.uint8]]]:
    """``n_snips`` snips with their stalk's exact 0/1 mask, drawn from random frames and boxes."""
    rng = np.random.default_rng(seed)
    candidates: list[tuple[EpisodeFrame, int]] = []
    for e in episodes:
        candidates += [(f, k) for f in episode_frames(e, config) for k in range(len(f.ids))]
    if not candidates:
        raise DataFormatError("snip training set: the episodes show no stalk boxes")
    snips, masks = [], []
    instances: dict[tuple[str, int], NDArray[np.uint16]] = {}
    for attempt in rng.permutation(len(candidates) * 4) % len(candidates):
        if len(snips) == n_snips:
            break
        frame, k = candidates[int(attempt)]
        key = (frame.episode, frame.index)
        if key not in instances:
            instances[key] = read_label_png16(truth_mask_path(frame.episode, INSTANCE_DIR, frame.index))
        instance = instances[key]
        u0, v0, u1, v1 = frame.boxes[k].astype(int)
        rows = int(rng.integers(MIN_SNIP_ROWS, MAX_SNIP_ROWS + 1))
        rows = min(rows, v1 - v0)
        top = int(rng.integers(v0, v1 - rows + 1))
        c0, c1 = max(0, u0 - pad_px), min(instance.shape[1], u1 + pad_px)
        mask = (instance[top:top + rows, c0:c1] == frame.ids[k]).astype(np.uint8)
        if mask.sum() < MIN_SNIP_STALK_PX:
            continue
        snips.append(frame.image[top:top + rows, c0:c1].copy())
        masks.append(mask)
    if len(snips) < n_snips:
        raise DataFormatError(f"snip training set: found {len(snips)} snips showing their stalk, expected "
                              f"{n_snips}")
    return snips, masks


def whole_image_set(episodes: Sequence[str | os.PathLike[str]], max_images: int,
                    config: AgrivisionConfig | None = None
                    ) -> tuple[list[NDArray[np.uint8]], list[NDArray[np.uint8]]]:
    """Whole left images with a 0/1 mask of every stalk pixel (tillers and leaves background)."""
    frames = [f for e in episodes for f in episode_frames(e, config)]
    if len(frames) > max_images:
        pick = np.linspace(0, len(frames) - 1, max_images).round().astype(int)
        frames = [frames[k] for k in pick]
    masks = [(read_mask_png(truth_mask_path(f.episode, CLASS_DIR, f.index)) == STALK).astype(np.uint8)
             for f in frames]
    return [f.image for f in frames], masks


__all__ = ["MIN_BOX_PIXELS", "EpisodeFrame", "episode_frames", "detector_set", "snip_set", "whole_image_set"]
