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

Augmentation (training only, deterministic given ``seed``, epoch and index), at one of
:data:`AUGMENTATIONS` (:func:`augment_pair`):

* ``"basic"``: colour jitter (brightness, contrast, saturation factors uniform in
  ``1 +- COLOUR_JITTER``) and a horizontal flip with probability 0.5 applied to image and mask
  together. A horizontal flip mirrors the scene left-right, which keeps the meaning of the crop /
  lane classes (rows stay rows, lanes stay lanes); vertical flips would put the sky on the ground
  and are not used.
* ``"strong"`` (training on simulated images that must work on real photos): the flip, then a
  random scale-crop and a small rotation applied to image and mask together
  (:func:`random_scale_crop`, :func:`random_rotation`; the mask by nearest neighbour, pixels
  rotated in from outside the image labelled 0, which the loss ignores), then the photometric
  changes of a camera in the order light reaches it: a soft shadow ramp, blur, sensor noise,
  stronger colour jitter, white balance, gamma, a small hue rotation and JPEG re-encoding
  (:func:`photometric_strong`). The strengths are the ``STRONG_*`` constants below.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from PIL import Image
from torch.utils.data import Dataset, Subset

from agrivision.classes import CROP_ROW_CLASSES
from agrivision.errors import ConfigError, DataFormatError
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
#: Augmentation levels of :class:`SegmentationDataset` (see the module docstring).
AUGMENTATIONS: tuple[str, ...] = ("basic", "strong")

# Strengths of the "strong" augmentation (sim-to-real): wide enough that a network trained on
# rendered frames meets real cameras' framing, exposure, colour, optics and compression inside
# its training distribution; the hue rotation stays small so that green plants and yellow straw
# (or soil) keep apart.
#: Largest zoom of the random scale-crop; the zoom is uniform in ``[1, max]``.
STRONG_MAX_ZOOM = 1.35
#: Largest rotation about the image centre (degrees); uniform in ``+-`` this.
STRONG_MAX_ROTATION_DEG = 4.0
#: Brightness / contrast / saturation factors in ``[1 - j, 1 + j]``.
STRONG_COLOUR_JITTER = 0.35
#: Per-channel (white balance) gains, uniform in ``[low, high]``.
STRONG_CHANNEL_GAIN = (0.85, 1.15)
#: Gamma ``x -> x ** gamma`` on values in ``[0, 1]``, uniform in ``[low, high]``.
STRONG_GAMMA = (0.7, 1.4)
#: Largest hue rotation, as a fraction of the hue circle (0.03: +-10.8 deg).
STRONG_MAX_HUE_SHIFT = 0.03
#: Probability of a Gaussian blur, and its sigma range (px).
STRONG_BLUR_PROBABILITY = 0.3
STRONG_BLUR_SIGMA = (0.3, 1.5)
#: Largest sigma of the additive Gaussian noise (grey levels); uniform in ``[0, max]``.
STRONG_MAX_NOISE_SIGMA = 8.0
#: Probability of a JPEG re-encoding, and its quality range (inclusive).
STRONG_JPEG_PROBABILITY = 0.5
STRONG_JPEG_QUALITY = (25, 90)
#: Probability of a soft shadow (a linear brightness ramp across the image), and the range of
#: the darkest end's factor (the brightest end keeps factor 1).
STRONG_SHADOW_PROBABILITY = 0.3
STRONG_SHADOW_FACTOR = (0.6, 1.0)
#: Class of mask pixels that a rotation brings in from outside the image (ignored by the loss).
FILL_CLASS = 0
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


def _to_uint8(x: NDArray[np.floating]) -> UInt8Array:
    return np.clip(np.rint(x), 0, _UINT8_MAX).astype(np.uint8)


def random_scale_crop(image: UInt8Array, mask: UInt8Array, rng: np.random.Generator,
                      max_zoom: float = STRONG_MAX_ZOOM) -> tuple[UInt8Array, UInt8Array]:
    """Zoom into a random window of image and mask alike, back to their own sizes.

    The zoom ``z`` is uniform in ``[1, max_zoom]``; the window covers ``1 / z`` of the height and
    width at a uniform random position. It is given in fractions of the frame, so an image and
    a mask of different sizes (model input vs output) stay aligned.

    Args:
        image: ``(H, W, 3)`` uint8 RGB (resampled bilinearly).
        mask: ``(h, w)`` uint8 classes (resampled by nearest neighbour).
        rng: the item's generator (three draws).
        max_zoom: largest zoom, ``>= 1``.

    Returns:
        ``(H, W, 3)`` image and ``(h, w)`` mask.
    """
    zoom = rng.uniform(1.0, max_zoom)
    frac = 1.0 / zoom
    top, left = rng.uniform(0.0, 1.0 - frac, size=2)

    def crop(arr: UInt8Array, resample: Image.Resampling) -> UInt8Array:
        h, w = arr.shape[:2]
        box = (left * w, top * h, (left + frac) * w, (top + frac) * h)
        return np.asarray(Image.fromarray(arr).resize((w, h), resample, box=box))

    return crop(image, Image.Resampling.BILINEAR), crop(mask, Image.Resampling.NEAREST)


def random_rotation(image: UInt8Array, mask: UInt8Array, rng: np.random.Generator,
                    max_deg: float = STRONG_MAX_ROTATION_DEG) -> tuple[UInt8Array, UInt8Array]:
    """Rotate image and mask alike about the frame centre by an angle uniform in ``+-max_deg``.

    The image is resampled bilinearly with its border reflected; the mask by nearest neighbour
    with pixels from outside the frame set to :data:`FILL_CLASS`. A mask of another size than
    the image gets the same rotation in the image's pixel geometry (scaled to the mask grid).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(h, w)`` uint8 classes.
        rng: the item's generator (one draw).
        max_deg: largest angle (degrees).

    Returns:
        ``(H, W, 3)`` image and ``(h, w)`` mask.
    """
    angle = rng.uniform(-max_deg, max_deg)
    big_h, big_w = image.shape[:2]
    small_h, small_w = mask.shape[:2]
    rot = np.vstack([cv2.getRotationMatrix2D(((big_w - 1) / 2.0, (big_h - 1) / 2.0), angle, 1.0),
                     [0.0, 0.0, 1.0]])
    # Image pixel centres -> mask pixel centres (cv2's pixel i lies at coordinate i).
    sx, sy = small_w / big_w, small_h / big_h
    to_mask = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    rot_mask = to_mask @ rot @ np.linalg.inv(to_mask)
    out_image = cv2.warpAffine(image, rot[:2], (big_w, big_h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
    out_mask = cv2.warpAffine(mask, rot_mask[:2], (small_w, small_h), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=FILL_CLASS)
    return np.asarray(out_image, np.uint8), np.asarray(out_mask, np.uint8)


def channel_gains(image: UInt8Array, rng: np.random.Generator,
                  gains: tuple[float, float] = STRONG_CHANNEL_GAIN) -> UInt8Array:
    """White-balance change: each RGB channel of ``(H, W, 3)`` uint8 scaled by its own gain."""
    g = rng.uniform(gains[0], gains[1], size=3).astype(np.float32)
    return _to_uint8(image.astype(np.float32) * g)


def random_gamma(image: UInt8Array, rng: np.random.Generator,
                 gamma: tuple[float, float] = STRONG_GAMMA) -> UInt8Array:
    """``255 * (x / 255) ** g`` of a ``(H, W, 3)`` uint8 image, ``g`` uniform in ``gamma``."""
    g = rng.uniform(gamma[0], gamma[1])
    lut = _to_uint8(_UINT8_MAX * (np.arange(256, dtype=np.float64) / _UINT8_MAX) ** g)
    return lut[image]


def hue_rotation(image: UInt8Array, rng: np.random.Generator,
                 max_shift: float = STRONG_MAX_HUE_SHIFT) -> UInt8Array:
    """Rotate the hue of a ``(H, W, 3)`` uint8 RGB image by up to ``max_shift`` of the circle.

    A rotation of the RGB cube about its grey axis (greys stay grey, luma nearly kept), by an
    angle uniform in ``+-2 pi max_shift``.
    """
    theta = 2.0 * np.pi * rng.uniform(-max_shift, max_shift)
    cos, sin = np.cos(theta), np.sin(theta)
    third, root = 1.0 / 3.0, np.sqrt(1.0 / 3.0)
    # Rodrigues' rotation about the unit axis (1, 1, 1) / sqrt(3).
    a = cos + third * (1.0 - cos)
    b = third * (1.0 - cos) - root * sin
    c = third * (1.0 - cos) + root * sin
    matrix = np.array([[a, b, c], [c, a, b], [b, c, a]], dtype=np.float32)
    return _to_uint8(image.astype(np.float32) @ matrix.T)


def random_blur(image: UInt8Array, rng: np.random.Generator,
                probability: float = STRONG_BLUR_PROBABILITY,
                sigma: tuple[float, float] = STRONG_BLUR_SIGMA) -> UInt8Array:
    """Gaussian blur of a ``(H, W, 3)`` uint8 image with ``probability`` (sigma in px)."""
    if rng.random() >= probability:
        return image
    s = rng.uniform(sigma[0], sigma[1])
    return np.asarray(cv2.GaussianBlur(image, (0, 0), sigmaX=s, sigmaY=s,
                                       borderType=cv2.BORDER_REFLECT), np.uint8)


def gaussian_noise(image: UInt8Array, rng: np.random.Generator,
                   max_sigma: float = STRONG_MAX_NOISE_SIGMA) -> UInt8Array:
    """Additive Gaussian noise on a ``(H, W, 3)`` uint8 image, sigma uniform in
    ``[0, max_sigma]`` grey levels."""
    s = rng.uniform(0.0, max_sigma)
    noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(s)
    return _to_uint8(image.astype(np.float32) + noise)


def jpeg_reencode(image: UInt8Array, rng: np.random.Generator,
                  probability: float = STRONG_JPEG_PROBABILITY,
                  quality: tuple[int, int] = STRONG_JPEG_QUALITY) -> UInt8Array:
    """With ``probability``, a ``(H, W, 3)`` uint8 RGB image through JPEG at a quality uniform
    in ``quality`` (inclusive; OpenCV's encoder, 4:2:0 chroma as most cameras write)."""
    if rng.random() >= probability:
        return image
    q = int(rng.integers(quality[0], quality[1] + 1))
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]),
                            [cv2.IMWRITE_JPEG_QUALITY, q])
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if ok else None
    if decoded is None:  # pragma: no cover - OpenCV encodes and decodes any uint8 BGR image
        return image
    return np.ascontiguousarray(decoded[..., ::-1], dtype=np.uint8)


def random_shadow(image: UInt8Array, rng: np.random.Generator,
                  probability: float = STRONG_SHADOW_PROBABILITY,
                  factor: tuple[float, float] = STRONG_SHADOW_FACTOR) -> UInt8Array:
    """With ``probability``, a soft shadow: brightness times a linear ramp across the image.

    The ramp runs along a uniform random direction from a factor uniform in ``factor`` at the
    frame's one extreme to 1 at the opposite one.
    """
    if rng.random() >= probability:
        return image
    direction = rng.uniform(0.0, 2.0 * np.pi)
    darkest = rng.uniform(factor[0], factor[1])
    h, w = image.shape[:2]
    xx = np.arange(w, dtype=np.float32)[None, :] * np.float32(np.cos(direction))
    yy = np.arange(h, dtype=np.float32)[:, None] * np.float32(np.sin(direction))
    t = xx + yy  # (h, w)
    span = float(t.max() - t.min())
    t = (t - t.min()) / span if span > 0 else np.zeros_like(t)
    ramp = np.float32(darkest) + (np.float32(1.0) - np.float32(darkest)) * t
    return _to_uint8(image.astype(np.float32) * ramp[..., None])


def photometric_strong(image: UInt8Array, rng: np.random.Generator) -> UInt8Array:
    """The photometric part of the "strong" augmentation of a ``(H, W, 3)`` uint8 RGB image:
    shadow, blur, noise, colour jitter (:data:`STRONG_COLOUR_JITTER`), white balance, gamma, hue,
    JPEG, in that order."""
    image = random_shadow(image, rng)
    image = random_blur(image, rng)
    image = gaussian_noise(image, rng)
    image = colour_jitter(image, rng, STRONG_COLOUR_JITTER)
    image = channel_gains(image, rng)
    image = random_gamma(image, rng)
    image = hue_rotation(image, rng)
    return jpeg_reencode(image, rng)


def augment_pair(image: UInt8Array, mask: UInt8Array, rng: np.random.Generator,
                 level: str = "basic") -> tuple[UInt8Array, UInt8Array]:
    """Augment a training item at ``level`` (one of :data:`AUGMENTATIONS`).

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(h, w)`` uint8 classes (geometric changes follow the image).
        rng: the item's generator (:class:`SegmentationDataset` seeds it with
            ``(seed, epoch, index)``).
        level: ``"basic"`` (colour jitter, flip) or ``"strong"`` (see the module docstring).

    Returns:
        ``(H, W, 3)`` image and ``(h, w)`` mask (possibly views of the inputs).

    Raises:
        ConfigError: an unknown level.
    """
    if level == "basic":
        image = colour_jitter(image, rng)
        if rng.random() < FLIP_PROBABILITY:
            image, mask = image[:, ::-1], mask[:, ::-1]
        return image, mask
    if level != "strong":
        raise ConfigError(f"augmentation: unknown level {level!r}; choose one of "
                          f"{', '.join(AUGMENTATIONS)}")
    if rng.random() < FLIP_PROBABILITY:
        image, mask = image[:, ::-1], mask[:, ::-1]
    image, mask = np.ascontiguousarray(image), np.ascontiguousarray(mask)
    image, mask = random_scale_crop(image, mask, rng)
    image, mask = random_rotation(image, mask, rng)
    return photometric_strong(image, rng), mask


class SegmentationDataset(Dataset):
    """Image + mask folders as ``(image (3, H_in, W_in) float32, mask (H_out, W_out) int64)``.

    Args:
        images_dir: folder of RGB images.
        masks_dir: folder of masks named like the images (``<stem>.png``, else
            ``<stem>.json`` Labelme).
        size: model input ``(H_in, W_in)``.
        mask_size: model output ``(H_out, W_out)``; default ``size``.
        augment: augment the items (at ``augmentation``).
        augmentation: ``"basic"`` (colour jitter, horizontal flips) or ``"strong"`` (adds
            scale-crop, rotation and camera-like photometric changes; :func:`augment_pair`).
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
        ConfigError: an unknown ``augmentation``.
    """

    def __init__(self, images_dir: str | os.PathLike[str], masks_dir: str | os.PathLike[str],
                 size: Sequence[int], mask_size: Sequence[int] | None = None,
                 augment: bool = False, seed: int = 0, num_classes: int = len(CLASS_NAMES),
                 label_to_class: Mapping[str, int] | None = None, cache: bool = False,
                 augmentation: str = "basic") -> None:
        if augmentation not in AUGMENTATIONS:
            raise ConfigError(f"augmentation: unknown level {augmentation!r}; choose one of "
                              f"{', '.join(AUGMENTATIONS)}")
        self.images_dir = Path(images_dir)
        self.masks_dir = Path(masks_dir)
        for name, folder in (("images", self.images_dir), ("masks", self.masks_dir)):
            if not folder.is_dir():
                raise DataFormatError(f"{folder}: {name} folder not found")
        self.size = _check_size("size", size)
        self.mask_size = self.size if mask_size is None else _check_size("mask_size", mask_size)
        self.augment = augment
        self.augmentation = augmentation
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
            image, mask = augment_pair(image, mask, rng, self.augmentation)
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
