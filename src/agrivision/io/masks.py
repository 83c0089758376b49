"""Class masks as PNG, colour palettes and overlays; RGB image read / write.

Masks are ``(H, W)`` uint8 class ids (crop rows: 0 background / outside model, 1 crop,
2 lane). They are stored as 8-bit greyscale PNG (lossless); reading also accepts palette
("P") PNGs, whose pixel values are the palette indices, i.e. the class ids. Images are
``(H, W, 3)`` uint8 RGB. All writers are atomic.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PIL import Image, UnidentifiedImageError

from agrivision.errors import DataFormatError
from agrivision.io.atomic import atomic_path

UInt8Array = NDArray[np.uint8]

#: Default crop-row palette (RGB per class id): 0 background black, 1 crop green,
#: 2 lane magenta.
DEFAULT_PALETTE: UInt8Array = np.array([[0, 0, 0], [0, 200, 0], [220, 0, 220]],
                                       dtype=np.uint8)
#: Largest value a uint8 channel holds.
UINT8_MAX = 255
#: Number of colour channels of an RGB image.
RGB_CHANNELS = 3
#: JPEG quality used by :func:`write_image` for ``.jpg`` / ``.jpeg`` targets.
JPEG_QUALITY = 95
#: Pillow modes read as single-channel class masks.
_MASK_MODES = ("L", "P", "1", "I;16", "I;16B", "I;16L", "I")
#: Pillow modes converted to RGB by :func:`read_image` (others are refused).
_IMAGE_MODES = ("RGB", "RGBA", "L", "LA", "P", "PA", "CMYK", "YCbCr", "1")


def _check_mask(where: str, mask: ArrayLike) -> UInt8Array:
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise DataFormatError(f"{where}: expected a (H, W) mask, got shape {arr.shape}")
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8)
    if np.issubdtype(arr.dtype, np.floating):
        detail = " containing NaN" if np.isnan(arr).any() else ""
        raise DataFormatError(f"{where}: expected a uint8 class mask, got {arr.dtype}{detail}")
    if arr.dtype != np.uint8:
        raise DataFormatError(f"{where}: expected a uint8 class mask, got {arr.dtype}")
    return arr


def _check_rgb(where: str, image: ArrayLike) -> UInt8Array:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != RGB_CHANNELS:
        raise DataFormatError(f"{where}: expected an (H, W, 3) RGB image, got shape "
                              f"{arr.shape}")
    if arr.dtype != np.uint8:
        raise DataFormatError(f"{where}: expected a uint8 RGB image, got {arr.dtype}")
    return arr


def _palette_array(palette: ArrayLike | Mapping[int, Sequence[int]]) -> UInt8Array:
    if isinstance(palette, Mapping):
        if not palette:
            raise DataFormatError("palette: expected at least one class colour")
        size = max(int(k) for k in palette) + 1
        table = np.zeros((size, RGB_CHANNELS), dtype=np.int64)
        for k, colour in palette.items():
            table[int(k)] = np.asarray(colour)
        pal = table
    else:
        pal = np.asarray(palette)
    if pal.ndim != 2 or pal.shape[1] != RGB_CHANNELS or len(pal) == 0:
        raise DataFormatError(f"palette: expected (K, 3) RGB colours, got shape {pal.shape}")
    if not np.issubdtype(pal.dtype, np.integer) or pal.min() < 0 or pal.max() > UINT8_MAX:
        raise DataFormatError("palette: expected integer RGB values in 0..255")
    return pal.astype(np.uint8)


# ----------------------------------------------------------------------------- masks


def write_mask_png(path: str | os.PathLike[str], mask: ArrayLike) -> None:
    """Write a ``(H, W)`` uint8 class mask as an 8-bit greyscale PNG (lossless, atomic).

    Args:
        path: target file; its suffix must be ``.png``.
        mask: ``(H, W)`` uint8 class ids (a bool mask is written as 0 / 1).

    Raises:
        DataFormatError: wrong suffix, shape or dtype (floats, NaN).
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise DataFormatError(f"{target}: masks are written as lossless PNG; expected a "
                              ".png suffix")
    arr = _check_mask(str(target), mask)
    with atomic_path(target) as tmp:
        Image.fromarray(np.ascontiguousarray(arr)).save(tmp, format="PNG")


def _open_image(source: Path) -> Image.Image:
    try:
        img = Image.open(source)
        img.load()  # decode now, so a truncated file fails here
    except FileNotFoundError as err:
        raise DataFormatError(f"{source}: image file not found") from err
    except UnidentifiedImageError as err:
        raise DataFormatError(f"{source}: not a readable image (corrupt or unknown format)") \
            from err
    except (OSError, ValueError, SyntaxError) as err:
        raise DataFormatError(f"{source}: cannot decode image: {err}") from err
    return img


def read_mask_png(path: str | os.PathLike[str],
                  expected_shape: tuple[int, int] | None = None) -> UInt8Array:
    """Read a single-channel class mask (greyscale or palette PNG).

    Args:
        path: the mask file.
        expected_shape: ``(H, W)`` the mask must have, e.g. its image's size.

    Returns:
        ``(H, W)`` uint8 class ids (palette PNGs give their palette indices).

    Raises:
        DataFormatError: missing / corrupt file, an RGB(A) or two-channel image, 16-bit values
            above 255, or a size other than ``expected_shape`` (naming both sizes).
    """
    source = Path(path)
    img = _open_image(source)
    if img.mode not in _MASK_MODES:
        raise DataFormatError(f"{source}: expected a single-channel (greyscale or palette) "
                              f"class mask, got a {img.mode} image; convert colours to "
                              "class ids first")
    arr = np.asarray(img)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8)
    if arr.dtype != np.uint8:
        if arr.size and (arr.min() < 0 or arr.max() > UINT8_MAX):
            raise DataFormatError(f"{source}: expected class ids in 0..255, got values up to "
                                  f"{arr.max()} ({img.mode} image)")
        arr = arr.astype(np.uint8)
    if expected_shape is not None and arr.shape != tuple(expected_shape):
        raise DataFormatError(f"{source}: expected a mask of {expected_shape[0]}x"
                              f"{expected_shape[1]} (HxW), got {arr.shape[0]}x{arr.shape[1]}")
    return np.ascontiguousarray(arr)


def colorize_mask(mask: ArrayLike,
                  palette: ArrayLike | Mapping[int, Sequence[int]] = DEFAULT_PALETTE
                  ) -> UInt8Array:
    """Colour a class mask.

    Args:
        mask: ``(H, W)`` uint8 class ids.
        palette: ``(K, 3)`` RGB per class id, or ``{class_id: (r, g, b)}`` (missing ids in
            between are black).

    Returns:
        ``(H, W, 3)`` uint8 RGB.

    Raises:
        DataFormatError: a bad mask or palette, or a class id without a colour.
    """
    arr = _check_mask("mask", mask)
    pal = _palette_array(palette)
    if arr.size and int(arr.max()) >= len(pal):
        raise DataFormatError(f"mask: class {int(arr.max())} has no colour; the palette has "
                              f"{len(pal)} entries")
    return pal[arr]


def overlay(image: ArrayLike, mask: ArrayLike,
            palette: ArrayLike | Mapping[int, Sequence[int]] = DEFAULT_PALETTE,
            alpha: float = 0.5, skip_class: int | None = 0) -> UInt8Array:
    """Blend a coloured mask over an RGB image.

    ``out = (1 - alpha) * image + alpha * colour(mask)`` per pixel, rounded; pixels of class
    ``skip_class`` (background by default) keep the image unchanged.

    Args:
        image: ``(H, W, 3)`` uint8 RGB.
        mask: ``(H, W)`` uint8 class ids.
        palette: as in :func:`colorize_mask`.
        alpha: mask opacity in [0, 1].
        skip_class: class left uncoloured, or None to colour every pixel.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    img = _check_rgb("image", image)
    arr = _check_mask("mask", mask)
    if img.shape[:2] != arr.shape:
        raise DataFormatError(f"overlay: image is {img.shape[0]}x{img.shape[1]} but mask is "
                              f"{arr.shape[0]}x{arr.shape[1]} (HxW)")
    if not 0.0 <= float(alpha) <= 1.0:
        raise DataFormatError(f"overlay: expected alpha in [0, 1], got {alpha}")
    colour = colorize_mask(arr, palette).astype(np.float64)
    blended = (1.0 - alpha) * img.astype(np.float64) + alpha * colour
    out = np.clip(np.rint(blended), 0, UINT8_MAX).astype(np.uint8)
    if skip_class is not None:
        keep = arr == skip_class
        out[keep] = img[keep]
    return out


# ----------------------------------------------------------------------------- images


def read_image(path: str | os.PathLike[str]) -> UInt8Array:
    """Read an 8-bit image file as ``(H, W, 3)`` uint8 RGB.

    Greyscale and palette images are expanded to RGB; alpha is dropped.

    Raises:
        DataFormatError: missing, corrupt or truncated file, or a 16-bit / float image (read
            depth images with a depth reader instead).
    """
    source = Path(path)
    img = _open_image(source)
    if img.mode not in _IMAGE_MODES:
        raise DataFormatError(f"{source}: expected an 8-bit colour or greyscale image, got "
                              f"mode {img.mode} (16-bit or float images are depth, not RGB)")
    if img.mode != "RGB":
        img = img.convert("RGB")
    return np.ascontiguousarray(np.asarray(img, dtype=np.uint8))


def read_gray(path: str | os.PathLike[str]) -> UInt8Array:
    """Read an 8-bit image file as ``(H, W)`` uint8 (a NIR or other single-band camera; colour
    images are converted to luminance).

    Raises:
        DataFormatError: missing, corrupt or truncated file, or a 16-bit / float image.
    """
    source = Path(path)
    img = _open_image(source)
    if img.mode not in _IMAGE_MODES:
        raise DataFormatError(f"{source}: expected an 8-bit single-band image, got mode {img.mode}")
    return np.ascontiguousarray(np.asarray(img.convert("L"), dtype=np.uint8))


#: Depth PNGs in the ROS / RealSense / TUM convention: uint16 millimetres, 0 = no return.
DEPTH_PNG_SCALE_M = 1e-3


def read_depth_png(path: str | os.PathLike[str], scale_m: float = DEPTH_PNG_SCALE_M) -> NDArray[np.float32]:
    """Read a 16-bit depth image (``scale_m`` metres per count, default millimetres) as ``(H, W)``
    float32 metres with NaN where there is no return (0).

    Raises:
        DataFormatError: missing, corrupt or truncated file, or not a 16-bit single-band image.
    """
    source = Path(path)
    img = _open_image(source)
    arr = np.asarray(img)
    if arr.ndim != 2 or arr.dtype not in (np.uint16, np.int32, np.uint8):
        raise DataFormatError(f"{source}: expected a 16-bit single-band depth image (mm), got mode "
                              f"{img.mode} {arr.shape}")
    if arr.dtype == np.uint8:
        raise DataFormatError(f"{source}: expected a 16-bit depth image (mm), got an 8-bit image")
    depth = arr.astype(np.float32) * np.float32(scale_m)
    return np.where(arr > 0, depth, np.float32(np.nan)).astype(np.float32)


def write_image(path: str | os.PathLike[str], rgb: ArrayLike) -> None:
    """Write an ``(H, W, 3)`` uint8 RGB image (format from the suffix; atomic).

    PNG is lossless; JPEG uses quality :data:`JPEG_QUALITY`.

    Raises:
        DataFormatError: wrong shape / dtype or an unknown suffix.
    """
    target = Path(path)
    arr = _check_rgb(str(target), rgb)
    fmt = Image.registered_extensions().get(target.suffix.lower())
    if fmt is None:
        raise DataFormatError(f"{target}: unknown image suffix {target.suffix!r}; expected "
                              "e.g. .png or .jpg")
    options = {"quality": JPEG_QUALITY} if fmt == "JPEG" else {}
    with atomic_path(target) as tmp:
        Image.fromarray(np.ascontiguousarray(arr)).save(tmp, format=fmt, **options)


#: Largest id a 16-bit label PNG holds.
UINT16_MAX = 65535


def write_label_png16(path: str | os.PathLike[str], labels: ArrayLike) -> None:
    """Write ``(H, W)`` integer labels 0..65535 (e.g. instance ids) as a 16-bit grey PNG.

    Raises:
        DataFormatError: wrong suffix or shape, non-integer values, or ids outside 0..65535.
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise DataFormatError(f"{target}: labels are written as lossless PNG; expected .png")
    arr = np.asarray(labels)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise DataFormatError(f"{target}: expected (H, W) integer labels, got {arr.dtype} {arr.shape}")
    if arr.size and (arr.min() < 0 or arr.max() > UINT16_MAX):
        raise DataFormatError(f"{target}: expected labels in 0..{UINT16_MAX}, got {arr.min()}..{arr.max()}")
    import cv2

    with atomic_path(target) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(arr.astype(np.uint16))):
            raise DataFormatError(f"{target}: OpenCV could not write the PNG")


def read_label_png16(path: str | os.PathLike[str],
                     expected_shape: tuple[int, int] | None = None) -> NDArray[np.uint16]:
    """Read a 16-bit (or 8-bit) single-channel label PNG as ``(H, W)`` uint16."""
    import cv2

    source = Path(path)
    if not source.is_file():
        raise DataFormatError(f"{source}: label file not found")
    arr = cv2.imread(str(source), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise DataFormatError(f"{source}: not a readable PNG (corrupt or unknown format)")
    if arr.ndim != 2:
        raise DataFormatError(f"{source}: expected a single-channel label image, got shape {arr.shape}")
    if expected_shape is not None and arr.shape != tuple(expected_shape):
        raise DataFormatError(f"{source}: expected {expected_shape[0]}x{expected_shape[1]} (HxW), "
                              f"got {arr.shape[0]}x{arr.shape[1]}")
    return arr.astype(np.uint16)
