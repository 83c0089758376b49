"""Training augmentation: "basic" unchanged, "strong" deterministic, aligned and in range."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from agrivision.errors import ConfigError
from agrivision.io.masks import write_image, write_mask_png
from agrivision.learn import data as learn_data
from agrivision.learn.data import (
    FLIP_PROBABILITY,
    SegmentationDataset,
    augment_pair,
    colour_jitter,
    hue_rotation,
    jpeg_reencode,
    normalize,
    random_rotation,
    random_shadow,
    resize_mask,
)
from agrivision.learn.train import TrainConfig

#: Frame size (H, W) of the alignment tests, and how many augmented draws they check.
SIZE = (64, 64)
DRAWS = 24
#: Colours of the left (class 1) and right (class 2) halves: red and blue.
LEFT_RGB, RIGHT_RGB = (220, 30, 30), (30, 30, 220)


def _halves(size: tuple[int, int] = SIZE) -> tuple[np.ndarray, np.ndarray]:
    """An image whose left half is red and right half blue; mask 1 left, 2 right."""
    h, w = size
    image = np.empty((h, w, 3), np.uint8)
    image[:, : w // 2], image[:, w // 2:] = LEFT_RGB, RIGHT_RGB
    mask = np.full((h, w), 2, np.uint8)
    mask[:, : w // 2] = 1
    return image, mask


def _agreement(image: np.ndarray, mask: np.ndarray) -> float:
    """Share of labelled mask pixels whose class says what the image shows (red = class 1)."""
    red = (image[..., 0].astype(int) > image[..., 2].astype(int)).astype(np.uint8)
    red = resize_mask(red, mask.shape) == 1  # onto the mask grid, as masks are resampled
    labelled = mask > 0
    return float(((red == (mask == 1)) & labelled).sum() / labelled.sum())


@pytest.fixture()
def random_dirs(tmp_path: Path) -> tuple[Path, Path]:
    images, masks = tmp_path / "images", tmp_path / "masks"
    rng = np.random.default_rng(123)
    for k in range(4):
        write_image(images / f"{k}.png", rng.integers(0, 256, (16, 24, 3), dtype=np.uint8))
        write_mask_png(masks / f"{k}.png", rng.integers(0, 3, (16, 24), dtype=np.uint8))
    return images, masks


def test_basic_is_colour_jitter_and_flip_byte_for_byte(random_dirs: tuple[Path, Path]) -> None:
    """"basic" draws what the code before the "strong" level drew: jitter, then one flip draw."""
    ds = SegmentationDataset(*random_dirs, size=(16, 24), augment=True, seed=5)
    assert ds.augmentation == "basic"
    flips = 0
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            image, mask = ds.load(i)
            rng = np.random.default_rng([5, epoch, i])
            expected = colour_jitter(image, rng)
            if rng.random() < FLIP_PROBABILITY:
                expected, mask = expected[:, ::-1], mask[:, ::-1]
                flips += 1
            got_image, got_mask = ds[i]
            assert got_image.numpy().tobytes() == normalize(expected).tobytes()
            assert np.array_equal(got_mask.numpy(), mask.astype(np.int64))
    assert 0 < flips < 2 * len(ds)


def test_strong_is_deterministic_and_differs_by_epoch(random_dirs: tuple[Path, Path]) -> None:
    ds = SegmentationDataset(*random_dirs, size=(16, 24), augment=True, seed=5,
                             augmentation="strong")
    basic = SegmentationDataset(*random_dirs, size=(16, 24), augment=True, seed=5)
    first = [ds[i] for i in range(len(ds))]
    for i, (image, mask) in enumerate(first):
        again = ds[i]
        assert torch.equal(image, again[0]) and torch.equal(mask, again[1])
        assert not torch.equal(image, basic[i][0])
    ds.set_epoch(1)
    assert all(not torch.equal(first[i][0], ds[i][0]) for i in range(len(ds)))
    # Same (seed, epoch, index) through the function itself: identical bytes.
    image, mask = _halves()
    a = augment_pair(image, mask, np.random.default_rng([1, 2, 3]), "strong")
    b = augment_pair(image, mask, np.random.default_rng([1, 2, 3]), "strong")
    c = augment_pair(image, mask, np.random.default_rng([1, 3, 3]), "strong")
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    # Without augmentation a "strong" dataset gives the plain items.
    plain = ds.with_augment(False)
    assert torch.equal(plain[0][0], torch.from_numpy(normalize(ds.load(0)[0])))


@pytest.mark.parametrize("mask_size", [SIZE, (32, 32)])
def test_strong_keeps_masks_on_their_pixels(mask_size: tuple[int, int]) -> None:
    """Red pixels and class-1 pixels coincide after scale-crop, rotation and photometry (also
    with a mask of half the image's size, as model output vs input)."""
    image, full_mask = _halves()
    mask = resize_mask(full_mask, mask_size)
    agreements, moved = [], 0
    for k in range(DRAWS):
        out_image, out_mask = augment_pair(image, mask, np.random.default_rng([0, k, k % 5]),
                                           "strong")
        assert out_image.shape == image.shape and out_mask.shape == mask_size
        assert out_image.dtype == np.uint8 and out_mask.dtype == np.uint8
        assert set(np.unique(out_mask)) <= {0, 1, 2}
        agreements.append(_agreement(out_image, out_mask))
        moved += not (np.array_equal(out_mask, mask) or np.array_equal(out_mask, mask[:, ::-1]))
    # One mask column of 32 at the boundary is 0.031; the same grid is finer.
    floor = 0.97 if mask_size == SIZE else 0.95
    assert min(agreements) > floor, agreements
    assert np.mean(agreements) > 0.98
    assert moved >= DRAWS * 3 // 4  # the geometry is on (a near-1 zoom and angle may move no label)


def test_rotation_fills_the_mask_with_class_0_and_reflects_the_image() -> None:
    image = np.full((*SIZE, 3), 200, np.uint8)
    mask = np.ones(SIZE, np.uint8)
    out_image, out_mask = random_rotation(image, mask, np.random.default_rng(0), max_deg=4.0)
    assert np.all(out_image == 200)  # reflected border: no black corners
    corners = out_mask[[0, 0, -1, -1], [0, -1, 0, -1]]
    assert set(np.unique(out_mask)) == {0, 1} and np.all(corners == 0)
    assert 0.0 < float((out_mask == 0).mean()) < 0.06  # a few degrees: thin corner wedges


def test_photometric_changes_stay_in_range() -> None:
    rng = np.random.default_rng(7)
    # A hue rotation at its limit keeps plants green and straw yellow, and greys grey.
    plant, straw, grey = (60, 160, 40), (200, 180, 90), (128, 128, 128)
    patch = np.array([[plant, straw, grey]], np.uint8)
    for shift in (-learn_data.STRONG_MAX_HUE_SHIFT, learn_data.STRONG_MAX_HUE_SHIFT):
        out = hue_rotation(patch, _FixedUniform(shift), max_shift=abs(shift)).astype(int)
        assert out[0, 0, 1] > out[0, 0, 0] + 60 and out[0, 0, 1] > out[0, 0, 2] + 60
        assert min(out[0, 1, 0], out[0, 1, 1]) > out[0, 1, 2] + 60
        assert np.abs(out[0, 2] - 128).max() <= 1
    # The shadow multiplies by 0.6 .. 1 along a ramp.
    flat = np.full((*SIZE, 3), 200, np.uint8)
    shaded = random_shadow(flat, rng, probability=1.0).astype(float) / 200.0
    assert 0.6 - 0.01 <= shaded.min() < shaded.max() <= 1.0 + 0.01
    # JPEG changes a noisy image but only by a few grey levels on average.
    noisy = np.random.default_rng(1).integers(60, 200, (*SIZE, 3), dtype=np.uint8)
    coded = jpeg_reencode(noisy, rng, probability=1.0)
    diff = np.abs(coded.astype(int) - noisy.astype(int)).mean()
    assert coded.shape == noisy.shape and 1.0 < diff < 40.0


def test_unknown_level_is_refused(random_dirs: tuple[Path, Path]) -> None:
    with pytest.raises(ConfigError, match="augmentation: unknown level 'wild'"):
        SegmentationDataset(*random_dirs, size=(16, 24), augmentation="wild")
    with pytest.raises(ValidationError, match="augmentation"):
        TrainConfig(augmentation="wild")
    assert TrainConfig().augmentation == "basic"


class _FixedUniform:
    """A stand-in generator whose ``uniform`` returns one value (the hue shift at its limit)."""

    def __init__(self, value: float) -> None:
        self.value = value

    def uniform(self, low: float, high: float) -> float:
        return self.value
