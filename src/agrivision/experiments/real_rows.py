"""A crop-row segmentation network scored on real photos of three public data sets.

The network (trained elsewhere, e.g. on simulated images) is a :data:`Segment` callable: an
``(H, W, 3)`` uint8 RGB photo to an ``(H, W)`` uint8 class mask of the same size (0
background, 1 crop, 2 lane; :mod:`agrivision.classes`). Each scorer also scores a baseline
that needs no network, writes overlays into an output folder and returns a plain dict of
numbers (JSON-ready; NaN where a score is undefined):

* :func:`score_strawberry` - Bakken et al. 2021's own frames (``autolabel_strawberry``): the
  network's mask against the automatic label (the field model projected with the authors'
  calibration and pose), frequency-weighted IoU without the background as in their Sec.
  IV-A.4. Baseline: Excess Green with Otsu's threshold, closed; vegetation = crop, the rest lane.
* :func:`score_crdld` - the Crop Row Detection Lincoln Dataset (de Silva et al. 2023): the
  row the robot straddles, from the mask, against the labelled centre line, with the scores
  of :mod:`agrivision.experiments.crdld`. Baseline: that module's curved-row comb detector.
* :func:`score_maize` - maize photos with navigation-ROI boxes (Yang et al. 2023): whether
  the followed row stays inside the near box. Baseline: the same curved-row detector.

The row followed in a mask (CRDLD and maize) is the active crop row of
:mod:`agrivision.rowfollow.guidance` (the crop component over the bottom-centre window,
followed run by run from the bottom up: :data:`ROW_CONFIG`) as a straight least-squares image
line through its run midpoints (:func:`~agrivision.rowfollow.guidance.active_row_image_line`),
over the same image rows as the truth it is compared with.

Bad input: a missing data set folder raises :class:`~agrivision.errors.DataFormatError`
naming it and what was expected; an unreadable photo or label is skipped and listed under
``skipped`` (name -> reason); a segmenter returning a mask of another shape (or not a class
mask) raises :class:`~agrivision.errors.DataFormatError` naming the expected and the got shape.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.classes import BACKGROUND, CROP, LANE, NUM_CROP_ROW_CLASSES
from agrivision.config import GuidanceConfig
from agrivision.croplines.vegetation import close_mask, exg, threshold_global
from agrivision.errors import AgrivisionError, DataFormatError
from agrivision.evaluation.segmentation import confusion_matrix, frequency_weighted_iou, iou_per_class
from agrivision.experiments import crdld
from agrivision.geometry import Mount, PinholeCamera
from agrivision.geometry.lines import Line2D
from agrivision.io.masks import overlay, read_image, write_image
from agrivision.rowfollow.fieldmodel import FieldModel
from agrivision.rowfollow.guidance import active_row_image_line
from agrivision.rowfollow.labels import LabelProjector

#: The network: ``(H, W, 3)`` uint8 RGB photo -> ``(H, W)`` uint8 class mask (0 / 1 / 2).
Segment = Callable[[NDArray[np.uint8]], NDArray[np.uint8]]
UInt8Array = NDArray[np.uint8]

# ---------------------------------------------------------------------------- overlays
#: Overlay colours (RGB per class id) like the authors' docs/example.png: crop yellow, lane
#: magenta (background left uncoloured).
OVERLAY_PALETTE = np.array([[0, 0, 0], [255, 230, 0], [255, 0, 255]], dtype=np.uint8)
#: Opacity of the blended mask.
OVERLAY_ALPHA = 0.45
#: Outline of the projected label (strawberry) and the baseline row (maize): cyan.
OUTLINE_COLOUR = (0, 255, 255)
#: The network's row (magenta, as crdld.DETECTED_COLOUR) and the near ROI box (white).
NETWORK_COLOUR = crdld.DETECTED_COLOUR
BOX_COLOUR = (255, 255, 255)
LINE_PX = 2
#: White gap between the photo and the overlay of a side-by-side figure (px).
PANEL_GAP_PX = 4

# ---------------------------------------------------------------------------- the active row
#: The row followed in a mask: guidance's active crop row (defaults: the component over the
#: bottom 25 % / central 30 % window, 4-connected, blobs >= 0.2 % of the image) followed run by
#: run from the bottom up ("tracked"), because a network's crop rows merge towards the
#: vanishing point and the whole component's leftmost / rightmost pixels are then other rows'.
ROW_CONFIG = GuidanceConfig(active_row="tracked")

# ---------------------------------------------------------------------------- strawberry
#: Bakken et al. 2021's camera mounting (SOURCE.md): 0.96 m high, pitched 22.15 deg down,
#: 3.3 cm right of the robot's centre line.
STRAWBERRY_HEIGHT_M = 0.96
STRAWBERRY_TILT_DOWN_DEG = 22.15
STRAWBERRY_LATERAL_M = -0.033
STRAWBERRY_CAMERA = "data/realsense_model.xml"
#: Posed frames: (lateral offset m, yaw rad) of the robot relative to the centre bed
#: (hard-coded in the authors' demo, SOURCE.md).
STRAWBERRY_POSES: dict[str, tuple[float, float]] = {
    "data/slalom.png": (0.2309212808500685, -0.08151692116980125),
    "data/straight.png": (0.0, 0.0),
}
#: All four frames shown (the last two have no pose, so no label and no score).
STRAWBERRY_FRAMES = ("data/slalom.png", "data/straight.png",
                     "data_initial_commit/20201003_L5_S_slaloam_00085.png",
                     "data_initial_commit/demo_im.png")
#: The field model of SOURCE.md: lane spacing 1.25 m, crop duty cycle 0.48 (beds 0.60 m wide,
#: lanes 0.65 m), strips from 0 to 5 m ahead, three beds and the two lanes between them, so
#: strip edges at -1.55, -0.95, -0.30, 0.30, 0.95, 1.55 m. :class:`FieldModel`'s defaults are
#: exactly these (checked in tests/experiments/test_real_rows.py).
STRAWBERRY_FIELD = FieldModel()
#: Baseline closing kernel: this fraction of the image width (16 px at 640 px: joins the leaves
#: of a bed, keeps the 0.65 m lanes open).
CLOSE_KERNEL_FRACTION = 1 / 40
#: Baseline: pixels with ``R + G + B`` below this (8-bit counts) take no part in the threshold
#: and are never vegetation: their chromaticity is sensor noise (a (0, 2, 0) pixel has ExG 2).
#: On straight.png 0.5 % of the pixels (shadows under the leaves, mean R + G + B about 7) sit
#: at ExG ~ 2 and pull Otsu's threshold from about 0.08 to 0.63, so almost nothing is crop
#: (fwIoU 0.37; 0.71 without them; slalom.png 0.77 -> 0.78).
DARK_BELOW = 30

# ---------------------------------------------------------------------------- maize
MAIZE_IMAGES = "mydata/images/test"
MAIZE_LABELS = "mydata/labels/test"
#: YOLO label line: ``class x_center y_center width height`` (normalised).
YOLO_FIELDS = 5
#: Maize overlays are shrunk to this width (px).
MAIZE_OVERLAY_WIDTH_PX = 960


# ============================================================================ shared steps


def _output_folder(out: Path) -> Path:
    """``out``, created. Not :func:`~agrivision.experiments.common.check_output`: these scores
    run inside an experiment whose clock that would restart."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataFormatError(f"{out}: output exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _dataset_folder(root: Path, expected: str) -> Path:
    root = Path(root)
    if not root.is_dir():
        raise DataFormatError(f"{root}: data set folder not found; expected {expected}")
    return root


def segment_checked(segment: Segment, rgb: UInt8Array) -> UInt8Array:
    """Run ``segment`` on an ``(H, W, 3)`` photo and check its output is an ``(H, W)`` integer
    class mask with values in ``[0, 3)``; returned as uint8.

    Raises:
        DataFormatError: another shape (the message names the expected and the got one), a
            non-integer dtype or class values outside ``[0, 3)``.
    """
    h, w = rgb.shape[:2]
    mask = np.asarray(segment(rgb))
    if mask.shape != (h, w):
        raise DataFormatError(f"segment: expected a class mask of shape {(h, w)} for a {w}x{h} "
                              f"photo, got shape {mask.shape}")
    if mask.dtype == np.bool_ or not np.issubdtype(mask.dtype, np.integer):
        raise DataFormatError(f"segment: expected an integer (uint8) class mask, got dtype {mask.dtype}")
    if mask.size and (int(mask.min()) < 0 or int(mask.max()) >= NUM_CROP_ROW_CLASSES):
        raise DataFormatError(f"segment: class values {np.unique(mask).tolist()} outside "
                              f"[0, {NUM_CROP_ROW_CLASSES})")
    return mask.astype(np.uint8, copy=False)


def blend(rgb: UInt8Array, mask: UInt8Array) -> UInt8Array:
    """``(H, W, 3)`` photo with the class mask blended (crop yellow, lane magenta)."""
    return overlay(rgb, mask, OVERLAY_PALETTE, alpha=OVERLAY_ALPHA, skip_class=BACKGROUND)


def _side_by_side(left: UInt8Array, right: UInt8Array) -> UInt8Array:
    gap = np.full((left.shape[0], PANEL_GAP_PX, 3), 255, np.uint8)
    return np.ascontiguousarray(np.hstack([left, gap, right]))


def _skip_reason(problem: Exception) -> str:
    return " ".join(str(problem).split())


# ============================================================================ strawberry


def strawberry_projector(root: Path) -> LabelProjector:
    """Bakken et al. 2021's label projection for the ``autolabel_strawberry`` frames: the
    camera of ``data/realsense_model.xml``, their mounting and :data:`STRAWBERRY_FIELD`."""
    camera = PinholeCamera.from_file(Path(root) / STRAWBERRY_CAMERA)
    mount = Mount.tilted(height=STRAWBERRY_HEIGHT_M, tilt_down=math.radians(STRAWBERRY_TILT_DOWN_DEG),
                         lateral=STRAWBERRY_LATERAL_M)
    return LabelProjector(camera, mount, STRAWBERRY_FIELD)


def exg_baseline(rgb: UInt8Array) -> UInt8Array:
    """Network-free ``(H, W)`` uint8 crop / lane mask of an ``(H, W, 3)`` uint8 photo: Excess
    Green on chromatic coordinates (Woebbecke et al. 1995,
    :func:`agrivision.croplines.vegetation.exg`) with Otsu's threshold over the pixels not darker
    than :data:`DARK_BELOW` (:func:`~agrivision.croplines.vegetation.threshold_global`), closed
    with a disc about :data:`CLOSE_KERNEL_FRACTION` of the width across; vegetation crop, the
    rest lane."""
    bright = rgb.astype(np.int32).sum(axis=-1) >= DARK_BELOW
    radius = max(1, round(CLOSE_KERNEL_FRACTION * rgb.shape[1] / 2))
    vegetation = close_mask(threshold_global(exg(rgb), bright, "otsu"), radius)
    return np.where(vegetation, CROP, LANE).astype(np.uint8)


def _label_scores(label: UInt8Array, mask: UInt8Array) -> dict[str, float]:
    conf = confusion_matrix(label, mask, ignore_index=BACKGROUND)
    iou = iou_per_class(conf)
    return {"fw_iou": frequency_weighted_iou(conf), "iou_crop": float(iou[CROP]),
            "iou_lane": float(iou[LANE])}


def _label_outline(image: UInt8Array, label: UInt8Array) -> UInt8Array:
    """The class boundaries of ``label`` (not the image border) drawn over ``image``."""
    out = np.ascontiguousarray(image.copy())
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    edge = np.zeros(label.shape, bool)
    for cls in (CROP, LANE):
        inside = (label == cls).astype(np.uint8)
        edge |= (inside > cv2.erode(inside, cross)).astype(bool)  # erosion keeps the image border
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((LINE_PX, LINE_PX), np.uint8)).astype(bool)
    out[edge] = OUTLINE_COLOUR
    return out


def score_strawberry(segment: Segment, root: Path, out: Path) -> dict[str, Any]:
    """Score ``segment`` on the strawberry frames of Bakken et al. 2021 against their
    automatic label.

    The label of ``data/slalom.png`` and ``data/straight.png`` is the field model
    (:data:`STRAWBERRY_FIELD`: SOURCE.md's 1.25 m lane spacing, 0.48 duty cycle, 5 m extent,
    which are :class:`FieldModel`'s defaults) projected with the camera of
    ``data/realsense_model.xml``, the mounting of SOURCE.md and the pose of each frame
    (:data:`STRAWBERRY_POSES`), as in tests/rowfollow/test_labels.py. The score is the
    frequency-weighted IoU of crop and lane over the label's crop and lane pixels
    (``confusion_matrix(..., ignore_index=0)``: what lies outside the model is not scored).

    Args:
        segment: the network (:data:`Segment`).
        root: the ``autolabel_strawberry`` folder.
        out: output folder (created): ``strawberry_<stem>.png`` for each of the four frames,
            photo | mask blended (crop yellow, lane magenta), the label outlined in cyan on the
            two posed frames.

    Returns:
        ``fw_iou`` (slalom.png, the goal figure), ``fw_iou_straight``, ``iou_crop`` and
        ``iou_lane`` (slalom.png), ``per_frame`` (stem -> those three), ``baseline`` (the same
        keys for :func:`exg_baseline`) and ``skipped`` (frame -> reason). Scores of a skipped
        frame are NaN.

    Raises:
        DataFormatError: ``root`` or its camera file is missing; a segmenter output of another
            shape.
    """
    root = _dataset_folder(root, f"the autolabel_strawberry folder ({STRAWBERRY_CAMERA}, "
                                 f"{', '.join(STRAWBERRY_FRAMES)})")
    if not (root / STRAWBERRY_CAMERA).is_file():
        raise DataFormatError(f"{root / STRAWBERRY_CAMERA}: camera model not found; expected the "
                              "autolabel_strawberry folder (data/realsense_model.xml)")
    out = _output_folder(out)
    projector = strawberry_projector(root)
    cam = projector.camera
    per_frame: dict[str, dict[str, float]] = {}
    baseline: dict[str, dict[str, float]] = {}
    skipped: dict[str, str] = {}
    for name in STRAWBERRY_FRAMES:
        path = root / name
        try:
            rgb = read_image(path)
        except AgrivisionError as problem:
            skipped[name] = _skip_reason(problem)
            continue
        mask = segment_checked(segment, rgb)
        shown = blend(rgb, mask)
        if name in STRAWBERRY_POSES:
            if rgb.shape[:2] != (cam.height, cam.width):
                skipped[name] = (f"photo {rgb.shape[1]}x{rgb.shape[0]}, camera model "
                                 f"{cam.width}x{cam.height}")
            else:
                label = projector.project(*STRAWBERRY_POSES[name])
                per_frame[path.stem] = _label_scores(label, mask)
                baseline[path.stem] = _label_scores(label, exg_baseline(rgb))
                shown = _label_outline(shown, label)
        write_image(out / f"strawberry_{path.stem}.png", _side_by_side(rgb, shown))
    return {**_strawberry_summary(per_frame), "per_frame": per_frame,
            "baseline": {**_strawberry_summary(baseline), "per_frame": baseline},
            "skipped": skipped}


def _strawberry_summary(per_frame: dict[str, dict[str, float]]) -> dict[str, float]:
    nan = {"fw_iou": math.nan, "iou_crop": math.nan, "iou_lane": math.nan}
    slalom = per_frame.get(Path(STRAWBERRY_FRAMES[0]).stem, nan)
    straight = per_frame.get(Path(STRAWBERRY_FRAMES[1]).stem, nan)
    return {"fw_iou": slalom["fw_iou"], "fw_iou_straight": straight["fw_iou"],
            "iou_crop": slalom["iou_crop"], "iou_lane": slalom["iou_lane"]}


# ============================================================================ CRDLD


def mask_central_row(mask: UInt8Array, v_from: float) -> Line2D | None:
    """The row followed in an ``(H, W)`` class mask (module docstring) as a straight image line
    fitted over the image rows ``v >= v_from`` (None: no active crop row)."""
    return active_row_image_line(mask, ROW_CONFIG, v_from=v_from)


def score_crdld(segment: Segment, root: Path, out: Path, limit: int | None = None) -> dict[str, Any]:
    """Score ``segment`` on CRDLD's test photos (de Silva et al. 2023): the row the robot
    straddles.

    The network's central row is :func:`mask_central_row` over the image rows below
    ``crdld.LABEL_SEPARATE_BELOW * H`` (where the labelled lines are fitted: like with like),
    scored as :mod:`agrivision.experiments.crdld` scores its detector
    (:func:`~agrivision.experiments.crdld.score_central_row`: right row when the mean distance
    to the labelled central line is below ``crdld.RIGHT_ROW_TOLERANCE`` row spacings). The
    baseline is :func:`~agrivision.experiments.crdld.detect_central_row`.

    Args:
        segment: the network (:data:`Segment`).
        root: the ``crdld`` folder (``CRDLDv2/Test Dataset/{image,label}``).
        out: output folder (created): ``crdld_<stem>.png`` for the first four images and
            ``crdld_worst_<stem>.png`` for the network's ``crdld.WORST_SHOWN`` worst (photo with
            the mask blended, labelled lines yellow, the network's row magenta).
        limit: score only the first ``limit`` images (in numeric order).

    Returns:
        :func:`~agrivision.experiments.crdld.summarise_central_rows`'s keys
        (``right_row_fraction``, ``angle_deg_median``, ``offset_px_median``, ``n_images``,
        ``n_without_detection``, ...), ``per_image`` (stem -> scores), ``baseline`` (the same
        keys for the detector) and ``skipped`` (file -> reason).

    Raises:
        DataFormatError: ``root`` missing or without CRDLD's layout, no image could be scored,
            a segmenter output of another shape.
    """
    root = _dataset_folder(root, "the crdld folder (CRDLDv2/Test Dataset/image and label)")
    out = _output_folder(out)
    items = crdld.pairs(root)[:limit]
    if not items:
        raise DataFormatError(f"{root}: expected CRDLD test images with labels, found none")
    network: dict[str, dict[str, float | bool]] = {}
    baseline: dict[str, dict[str, float | bool]] = {}
    skipped: dict[str, str] = {}
    kept: dict[str, tuple[Path, list[Line2D], UInt8Array, Line2D | None]] = {}
    for image_path, label_path in items:
        try:  # the batch rule of crdld.run: an unreadable photo or label is skipped and listed
            rgb, truth = crdld.read_pair(image_path, label_path)
        except AgrivisionError as problem:
            skipped[image_path.name] = _skip_reason(problem)
            continue
        h, w = rgb.shape[:2]
        mask = segment_checked(segment, rgb)
        line = mask_central_row(mask, int(crdld.LABEL_SEPARATE_BELOW * h))
        network[image_path.stem] = crdld.score_central_row(line, truth, h, w)
        baseline[image_path.stem] = crdld.score_central_row(crdld.detect_central_row(rgb), truth, h, w)
        kept[image_path.stem] = (image_path, truth, mask, line)
    if not network:
        raise DataFormatError(f"{root}: no CRDLD image could be scored ({len(skipped)} skipped)")
    fixed = list(kept)[:crdld.WORST_SHOWN]
    shown = [(f"crdld_{stem}.png", stem) for stem in fixed]
    shown += [(f"crdld_worst_{stem}.png", stem) for stem in crdld.worst_images(network)]
    for file_name, stem in shown:
        image_path, truth, mask, line = kept[stem]
        write_image(out / file_name, crdld.draw_rows(blend(read_image(image_path), mask), truth, line))
    return {**crdld.summarise_central_rows(network), "per_image": network,
            "baseline": {**crdld.summarise_central_rows(baseline), "per_image": baseline},
            "skipped": skipped}


# ============================================================================ maize


def read_yolo_boxes(path: Path, width: int, height: int) -> NDArray[np.float64]:
    """``(N, 4)`` boxes ``(x_min, y_min, x_max, y_max)`` in pixels of a YOLO label file
    (``class x_center y_center width height`` per line, normalised; Yang et al. 2023's ROIs).

    Raises:
        DataFormatError: missing or unreadable file, a line without 5 numbers, no box.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise DataFormatError(f"{path}: cannot read the YOLO label ({err.__class__.__name__})") from err
    boxes = []
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError as err:
            raise DataFormatError(f"{path}:{number}: expected {YOLO_FIELDS} numbers, got {line!r}") from err
        if len(values) != YOLO_FIELDS or not all(math.isfinite(x) for x in values):
            raise DataFormatError(f"{path}:{number}: expected {YOLO_FIELDS} finite numbers, got {line!r}")
        _, xc, yc, bw, bh = values
        boxes.append([(xc - bw / 2) * width, (yc - bh / 2) * height,
                      (xc + bw / 2) * width, (yc + bh / 2) * height])
    if not boxes:
        raise DataFormatError(f"{path}: expected YOLO boxes, found none")
    return np.array(boxes, dtype=np.float64)


def near_box(boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """The near ROI of ``(N, 4)`` pixel boxes: the one lowest in the image (largest centre row),
    whatever the order of the lines."""
    return boxes[int(np.argmax(boxes[:, 1] + boxes[:, 3]))]


def line_in_box(line: Line2D | None, box: NDArray[np.float64], height: int) -> tuple[bool, list[float]]:
    """Whether ``line`` lies inside ``box`` ``(x_min, y_min, x_max, y_max)`` (px): its columns at
    the box's top edge, centre row and bottom edge (clipped to the image's ``height``) all lie
    within the box's columns. Returns that and the three columns (NaN without a line)."""
    x0, y0, x1, y1 = (float(b) for b in box)
    rows = np.array([y0, (y0 + y1) / 2, min(y1, height - 1.0)])
    if line is None:
        return False, [math.nan] * len(rows)
    columns = np.asarray(line.x_at(rows), dtype=np.float64)
    inside = bool(np.all(np.isfinite(columns)) and np.all((columns >= x0) & (columns <= x1)))
    return inside, [float(c) for c in columns]


def _maize_overlay(rgb: UInt8Array, mask: UInt8Array, box: NDArray[np.float64],
                   lines: list[tuple[Line2D | None, tuple[int, int, int]]]) -> UInt8Array:
    h, w = rgb.shape[:2]
    f = MAIZE_OVERLAY_WIDTH_PX / w
    size = (MAIZE_OVERLAY_WIDTH_PX, max(1, round(h * f)))
    small = np.asarray(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
    out = blend(small, np.asarray(cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST), dtype=np.uint8))

    def px(x: float) -> int:  # pixel centres at integers: x -> (x + 0.5) f - 0.5
        return round((x + 0.5) * f - 0.5)

    x0, y0, x1, y1 = (float(b) for b in box)
    cv2.rectangle(out, (px(x0), px(y0)), (px(x1), px(min(y1, h - 1.0))), BOX_COLOUR, LINE_PX)
    for line, colour in lines:
        if line is not None:
            ends = [(px(float(line.x_at(v))), px(v)) for v in (y0, h - 1.0)]
            cv2.line(out, ends[0], ends[1], colour, LINE_PX)
    return out


def _maize_entry(line: Line2D | None, box: NDArray[np.float64], height: int) -> dict[str, Any]:
    inside, columns = line_in_box(line, box, height)
    return {"inside": inside, "columns_px": columns, "box_px": [float(b) for b in box]}


def _inside_summary(per_image: dict[str, dict[str, Any]]) -> dict[str, float | int]:
    n = len(per_image)
    inside = sum(bool(m["inside"]) for m in per_image.values())
    return {"inside_fraction": inside / n if n else math.nan, "n_images": n}


def score_maize(segment: Segment, root: Path, out: Path) -> dict[str, Any]:
    """Score ``segment`` on the maize photos of Yang et al. 2023: does the followed row stay in
    the near navigation ROI?

    Each photo (``mydata/images/test/*.jpg``, 1920x1080) has four YOLO boxes around the central
    row pair (``mydata/labels/test/<stem>.txt``); the near one is the lowest (:func:`near_box`).
    The followed row is :func:`mask_central_row` fitted over the image rows from the near box's
    top edge down; it is inside when :func:`line_in_box`. The baseline is the curved-row comb
    detector's central row over the same image rows
    (:func:`agrivision.experiments.crdld.detect_central_row`).

    Args:
        segment: the network (:data:`Segment`).
        root: the ``maize_rows_roi`` folder.
        out: output folder (created): ``maize_<stem>.png`` for every photo (shrunk to
            :data:`MAIZE_OVERLAY_WIDTH_PX` wide, mask blended, near box white, network row
            magenta, baseline row cyan).

    Returns:
        ``inside_fraction``, ``n_images``, ``per_image`` (stem -> ``inside``, ``columns_px`` at
        the box's top, centre and bottom, ``box_px``), ``baseline`` (the same keys) and
        ``skipped`` (file -> reason).

    Raises:
        DataFormatError: ``root`` or its image folder missing, no photo in it, a segmenter
            output of another shape.
    """
    root = _dataset_folder(root, f"the maize_rows_roi folder ({MAIZE_IMAGES}/*.jpg, {MAIZE_LABELS}/*.txt)")
    images = sorted((root / MAIZE_IMAGES).glob("*.jpg"), key=lambda p: (len(p.stem), p.stem))
    if not images:
        raise DataFormatError(f"{root / MAIZE_IMAGES}: expected the maize test photos (*.jpg), found none")
    out = _output_folder(out)
    network: dict[str, dict[str, Any]] = {}
    baseline: dict[str, dict[str, Any]] = {}
    skipped: dict[str, str] = {}
    for path in images:
        try:
            rgb = read_image(path)
            h, w = rgb.shape[:2]
            box = near_box(read_yolo_boxes(root / MAIZE_LABELS / f"{path.stem}.txt", w, h))
        except AgrivisionError as problem:
            skipped[path.name] = _skip_reason(problem)
            continue
        mask = segment_checked(segment, rgb)
        line = mask_central_row(mask, float(box[1]))
        detected = crdld.detect_central_row(rgb, v_from=float(box[1]))
        network[path.stem] = _maize_entry(line, box, h)
        baseline[path.stem] = _maize_entry(detected, box, h)
        write_image(out / f"maize_{path.stem}.png",
                    _maize_overlay(rgb, mask, box, [(detected, OUTLINE_COLOUR), (line, NETWORK_COLOUR)]))
    return {**_inside_summary(network), "per_image": network,
            "baseline": {**_inside_summary(baseline), "per_image": baseline}, "skipped": skipped}


__all__ = ["Segment", "ROW_CONFIG", "exg_baseline", "line_in_box", "mask_central_row", "near_box",
           "read_yolo_boxes", "score_crdld", "score_maize", "score_strawberry", "segment_checked",
           "strawberry_projector"]
