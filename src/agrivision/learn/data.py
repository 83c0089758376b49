"""Training data for the segmentation models: image + mask folders, preprocessing, augmentation.

A dataset pairs every image in ``images_dir`` with the mask of the same stem in ``masks_dir``:
a single-channel PNG (the output of ``agrivision label`` or simulator ground truth) or, when no
PNG exists, a Labelme JSON file. Images without a mask are skipped and listed in
:attr:`SegmentationDataset.skipped`.

Preprocessing (shared by training, :func:`agrivision.learn.train.predict` and the ONNX Runtime
segmenter, so every backend sees identical inputs): the ``(H, W, 3)`` uint8 RGB image is resized
to the model input size with Pillow's bilinear filter, scaled to ``[0, 1]`` and normalised with
the ImageNet mean / std, giving ``(3, H_in, W_in)`` float32. Masks are resized with nearest
neighbour to the model output size.

Augmentation (training only, deterministic given ``seed``, epoch and index): colour jitter
(brightness, contrast, saturation factors uniform in ``1 +- COLOUR_JITTER``) and a horizontal
flip with probability 0.5 applied to image and mask together. A horizontal flip mirrors the
scene left-right, which keeps the meaning of the crop / lane classes (rows stay rows, lanes stay
lanes); vertical flips would put the sky on the ground and are not used.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from PIL import Image
from torch.utils.data import Dataset, Subset

from agrivision.classes import CROP_ROW_CLASSES
from agrivision.errors import DataFormatError
from agrivision.io.labelme import read_labelme_mask
from agrivision.io.masks import read_image, read_mask_png

#: Image file suffixes the dataset reads (case-insensitive).
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: Crop-row class names, indexed by class id (seed 1).
CLASS_NAMES: tuple[str, ...] = CROP_ROW_CLASSES
#: Labelme label -> class id used for JSON masks unless the caller gives another mapping.
DEFAULT_LABELME_CLASSES: dict[str, int] = {name: i for i, name in enumerate(CLASS_NAMES)}
#: ImageNet channel mean / std used to normalise inputs (torchvision's backbones expect them).
IMAGENET_MEAN: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: tuple[float, float, float] = (0.229, 0.224, 0.225)
#: Colour jitter strength: brightness / contrast / saturation factors in [1 - j, 1 + j].
COLOUR_JITTER = 0.2
#: Probability of a horizontal flip during augmentation.
FLIP_PROBABILITY = 0.5
_UINT8_MAX = 255.0
#: Luma weights (ITU-R BT.601) for contrast / saturation jitter.
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)

Size = tuple[int, int]
UInt8Array = NDArray[np.uint8]
Float32Array = NDArray[np.float32]


def _check_size(name: str, size: Sequence[int]) -> Size:
    if len(size) != 2 or min(int(s) for s in size) < 1:
        raise DataFormatError(f"{name}: expected (H, W) with H, W >= 1, got {tuple(size)}")
    return int(size[0]), int(size[1])


def resize_image(image: UInt8Array, size: Size) -> UInt8Array:
    """Resize ``(H, W, 3)`` uint8 RGB to ``size = (H', W')`` with Pillow's bilinear filter."""
    if image.shape[:2] == tuple(size):
        return image
    return np.asarray(Image.fromarray(image).resize((size[1], size[0]), Image.Resampling.BILINEAR))


def resize_mask(mask: UInt8Array, size: Size) -> UInt8Array:
    """Resize a ``(H, W)`` uint8 class mask to ``size = (H', W')`` with nearest neighbour."""
    if mask.shape[:2] == tuple(size):
        return mask
    return np.asarray(Image.fromarray(mask).resize((size[1], size[0]), Image.Resampling.NEAREST))


def normalize(images: NDArray[np.floating] | UInt8Array) -> Float32Array:
    """``(..., H, W, 3)`` RGB in 0..255 -> ``(..., 3, H, W)`` float32, ImageNet-normalised."""
    scaled = np.asarray(images, dtype=np.float32) / np.float32(_UINT8_MAX)
    out = (scaled - np.asarray(IMAGENET_MEAN, np.float32)) / np.asarray(IMAGENET_STD, np.float32)
    return np.ascontiguousarray(np.moveaxis(out, -1, -3), dtype=np.float32)


def preprocess(images: UInt8Array, input_size: Size) -> Float32Array:
    """Model input for a batch of images (the one preprocessing of every backend).

    Args:
        images: ``(N, H, W, 3)`` or ``(H, W, 3)`` uint8 RGB.
        input_size: model input ``(H_in, W_in)``.

    Returns:
        ``(N, 3, H_in, W_in)`` float32 (a single image gets ``N = 1``).

    Raises:
        DataFormatError: not uint8 RGB of that shape.
    """
    arr = np.asarray(images)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
        raise DataFormatError(f"images: expected (N, H, W, 3) uint8 RGB, got shape "
                              f"{np.asarray(images).shape} dtype {np.asarray(images).dtype}")
    size = _check_size("input_size", input_size)
    return normalize(np.stack([resize_image(im, size) for im in arr]))


def colour_jitter(image: UInt8Array, rng: np.random.Generator,
                  strength: float = COLOUR_JITTER) -> UInt8Array:
    """Random brightness, contrast and saturation change of a ``(H, W, 3)`` uint8 image.

    Factors are drawn uniformly from ``[1 - strength, 1 + strength]``: brightness scales all
    values, contrast scales the distance to the mean luma, saturation the distance of every
    pixel to its own luma.
    """
    b, c, s = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
    x = image.astype(np.float32) * b
    x = (x - float((x @ _LUMA).mean())) * c + float((x @ _LUMA).mean())
    grey = (x @ _LUMA)[..., None]
    x = grey + (x - grey) * s
    return np.clip(np.rint(x), 0, _UINT8_MAX).astype(np.uint8)


class SegmentationDataset(Dataset):
    """Image + mask folders as ``(image (3, H_in, W_in) float32, mask (H_out, W_out) int64)``.

    Args:
        images_dir: folder of RGB images.
        masks_dir: folder of masks named like the images (``<stem>.png``, else
            ``<stem>.json`` Labelme).
        size: model input ``(H_in, W_in)``.
        mask_size: model output ``(H_out, W_out)``; default ``size``.
        augment: apply colour jitter and horizontal flips.
        seed: augmentation seed; item ``i`` of epoch ``e`` (see :meth:`set_epoch`) always gets
            the same augmentation.
        num_classes: valid class ids are ``0 .. num_classes - 1``.
        label_to_class: Labelme label -> class id (default :data:`DEFAULT_LABELME_CLASSES`).
        cache: keep the resized (unaugmented) image and mask of each item in memory.

    Attributes:
        items: ``(image path, mask path)`` pairs, sorted by stem.
        skipped: images without a mask (paths), in stem order.
        image_sizes: ``(H, W)`` of the images, known after :meth:`drop_invalid` (empty before).

    Raises:
        DataFormatError: a folder is missing, or no image has a mask (the folders do not match).
    """

    def __init__(self, images_dir: str | os.PathLike[str], masks_dir: str | os.PathLike[str],
                 size: Sequence[int], mask_size: Sequence[int] | None = None,
                 augment: bool = False, seed: int = 0, num_classes: int = len(CLASS_NAMES),
                 label_to_class: Mapping[str, int] | None = None, cache: bool = False) -> None:
        self.images_dir = Path(images_dir)
        self.masks_dir = Path(masks_dir)
        for name, folder in (("images", self.images_dir), ("masks", self.masks_dir)):
            if not folder.is_dir():
                raise DataFormatError(f"{folder}: {name} folder not found")
        self.size = _check_size("size", size)
        self.mask_size = self.size if mask_size is None else _check_size("mask_size", mask_size)
        self.augment = augment
        self.seed = int(seed)
        self.num_classes = int(num_classes)
        self.label_to_class = dict(DEFAULT_LABELME_CLASSES if label_to_class is None
                                   else label_to_class)
        self.epoch = 0
        self._cache: dict[int, tuple[UInt8Array, UInt8Array]] | None = {} if cache else None
        images = sorted((p for p in self.images_dir.iterdir()
                         if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                        key=lambda p: p.stem)
        self.items: list[tuple[Path, Path]] = []
        self.skipped: list[Path] = []
        self.image_sizes: set[Size] = set()
        for img in images:
            png, js = self.masks_dir / f"{img.stem}.png", self.masks_dir / f"{img.stem}.json"
            mask = png if png.is_file() else js if js.is_file() else None
            if mask is None or mask.resolve() == img.resolve():
                self.skipped.append(img)
            else:
                self.items.append((img, mask))
        if not self.items:
            raise DataFormatError(
                f"{self.masks_dir}: no mask matches any of the {len(images)} images in "
                f"{self.images_dir} (masks must be <image stem>.png or .json)")

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose augmentations :meth:`__getitem__` draws."""
        self.epoch = int(epoch)

    def with_augment(self, augment: bool) -> SegmentationDataset:
        """A shallow copy with augmentation switched on or off (shares the cache)."""
        view = copy.copy(self)
        view.augment = augment
        return view

    def load(self, index: int) -> tuple[UInt8Array, UInt8Array]:
        """Resized, unaugmented ``(H_in, W_in, 3)`` image and ``(H_out, W_out)`` mask.

        Raises:
            DataFormatError: corrupt image or mask (naming the file), a mask whose size is
                neither the image's nor the output size, or class ids ``>= num_classes``.
        """
        if self._cache is not None and index in self._cache:
            return self._cache[index]
        img_path, mask_path = self.items[index]
        image = read_image(img_path)
        if mask_path.suffix.lower() == ".json":
            mask = read_labelme_mask(mask_path, self.label_to_class)
        else:
            mask = read_mask_png(mask_path)
        if mask.shape not in (image.shape[:2], self.mask_size):
            raise DataFormatError(f"{mask_path}: mask is {mask.shape[0]}x{mask.shape[1]} (HxW) but "
                                  f"its image {img_path.name} is {image.shape[0]}x"
                                  f"{image.shape[1]}")
        if mask.size and int(mask.max()) >= self.num_classes:
            bad = sorted(int(v) for v in np.unique(mask) if v >= self.num_classes)
            raise DataFormatError(f"{mask_path}: unknown class ids {bad} (expected 0.."
                                  f"{self.num_classes - 1}: {', '.join(CLASS_NAMES)})")
        out = (resize_image(image, self.size), resize_mask(mask, self.mask_size))
        if self._cache is not None:
            self._cache[index] = out
        return out

    def drop_invalid(self) -> list[tuple[Path, str]]:
        """Read every item once and drop those that cannot be trained on; records the image
        sizes of the items kept in :attr:`image_sizes`.

        Returns:
            ``(mask path, reason)`` of each dropped item (corrupt image or mask, size mismatch,
            unknown class ids), in stem order.

        Raises:
            DataFormatError: no valid item is left (naming the first reason).
        """
        kept: list[tuple[Path, Path]] = []
        dropped: list[tuple[Path, str]] = []
        sizes: set[Size] = set()
        for index, item in enumerate(self.items):
            try:
                self.load(index)
                with Image.open(item[0]) as im:  # header only: the size before resizing
                    sizes.add((im.height, im.width))
            except (DataFormatError, OSError) as err:
                dropped.append((item[1], str(err)))
            else:
                kept.append(item)
        self.image_sizes = sizes
        if not kept:
            raise DataFormatError(f"{self.masks_dir}: none of the {len(self.items)} masks can be "
                                  f"used (first: {dropped[0][1]})")
        if dropped and self._cache is not None:
            self._cache.clear()  # indices shift
        self.items = kept
        return dropped

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Item ``index``: ``(3, H_in, W_in)`` float32 image, ``(H_out, W_out)`` int64 mask."""
        image, mask = self.load(index)
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, index])
            image = colour_jitter(image, rng)
            if rng.random() < FLIP_PROBABILITY:
                image, mask = image[:, ::-1], mask[:, ::-1]
        return (torch.from_numpy(normalize(image)),
                torch.from_numpy(np.ascontiguousarray(mask).astype(np.int64)))


def check_image_size(shape: Sequence[int], expected: Sequence[int] | None, source: str) -> None:
    """Refuse an image whose ``(H, W)`` differs from the size a model was trained on.

    A model trained on 640x480 camera images resized to its input learns that resampling;
    feeding it another camera's 1280x720 images resized the same way changes what its masks
    mean without a word. ``expected=None`` (size unknown) accepts anything.

    Raises:
        DataFormatError: naming ``source``, both sizes, and how to resample on purpose.
    """
    if expected is None or tuple(shape[:2]) == tuple(expected):
        return
    raise DataFormatError(f"{source}: image is {shape[0]}x{shape[1]} (HxW) but the model was "
                          f"trained on {expected[0]}x{expected[1]} images; resample them on "
                          "purpose (--resize) or use a model trained at this size")


def split_train_val(dataset: Dataset, val_fraction: float = 0.2,
                    seed: int = 0) -> tuple[Subset, Subset]:
    """Random train / validation split (seed 1: 20 % validation).

    The validation subset of a :class:`SegmentationDataset` reads it without augmentation.

    Args:
        dataset: the dataset to split.
        val_fraction: share of items for validation, in ``[0, 1)``; at least one item goes to
            validation when the fraction is positive and the dataset has two or more items.
        seed: permutation seed.

    Returns:
        ``(train, val)`` subsets.

    Raises:
        DataFormatError: fraction outside ``[0, 1)``.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise DataFormatError(f"val_fraction: expected a value in [0, 1), got {val_fraction}")
    n = len(dataset)  # type: ignore[arg-type]
    n_val = int(round(n * val_fraction))
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    order = np.random.default_rng(seed).permutation(n)
    val_idx = sorted(int(i) for i in order[:n_val])
    train_idx = sorted(int(i) for i in order[n_val:])
    plain = dataset.with_augment(False) if isinstance(dataset, SegmentationDataset) else dataset
    return Subset(dataset, train_idx), Subset(plain, val_idx)
