"""StalkNet end to end (Baweja et al. 2017): train on one simulated sorghum field, test on another.

1. Two fields are simulated (:mod:`agrivision.sim.stalkfield`): a training field and a test
   field of ``TEST_RANGES`` ranges (the paper counted 29), with different seeds.
2. On the training field: the Faster R-CNN detector (images rotated by 90 deg; an unrotated one
   for the ablation), the per-snip FCN on ~100 snips (the paper's figure) and a whole-image FCN
   (the paper's comparison). Both networks are exported to ONNX; the test runs ONNX Runtime.
3. The test field goes through :class:`agrivision.stalks.runner.StalkRunner` (the runner of
   ``agrivision stalks measure``), once per variant:

   ``main``            rotated detector + per-snip FCN, views merged by position;
   ``unrotated``       the detector trained and run on unrotated images;
   ``whole_image_fcn`` the whole-image FCN's masks instead of the snip FCN's;
   ``exact_masks``     the renderer's instance masks instead of the FCN's (the detector's boxes);
   ``exact_boxes``     the truth boxes and masks: the geometric back end's own error;
   ``no_merge``        no multi-view merging: the paper's count (detections per image over the
                       field of view, times the range length) and every view's width scored.

Scores against the exact truth: count per range (R^2 as the coefficient of determination, the
paper's Pearson R^2 beside it, MAE), width at 12 in of each counted stalk matched to its true
stalk (MAE, bias; the calliper axis: along the row), detection AP50 on the test images (boxes of
stalks with at least ``MIN_BOX_PIXELS`` visible pixels), and seconds per image pair.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig
from agrivision.errors import ConfigError
from agrivision.evaluation.agreement import agreement
from agrivision.evaluation.boxes import average_precision
from agrivision.experiments.common import check_output, write_results
from agrivision.io.atomic import write_text_atomic
from agrivision.io.episode import INSTANCE_DIR, truth_mask_path
from agrivision.io.masks import read_label_png16, write_image
from agrivision.sim.stalkfield import StalkFieldSpec, StalkTruth, read_stalk_truth, simulate_stalk_field
from agrivision.sim.stalkplot import MEASURE_HEIGHT_M
from agrivision.stalks.checkpoint import DETECTOR_TASK, IMAGE_SEGMENTER_TASK, SNIP_SEGMENTER_TASK
from agrivision.stalks.count import MergedStalk, RangeCount
from agrivision.stalks.measure import Detections, FrameStalks
from agrivision.stalks.preview import frame_overlay
from agrivision.stalks.runner import ImageMasker, SnipMasker, StalkRunner
from agrivision.stalks.training import MIN_BOX_PIXELS, detector_set, snip_set, whole_image_set

#: Ranges of the training and test fields: 22 training ranges give ~390 images (the paper trained
#: on 400), the test field has the paper's 29 counted ranges.
TRAIN_RANGES, TEST_RANGES = 22, 29
QUICK_TRAIN_RANGES, QUICK_TEST_RANGES = 2, 3
#: Image size and focal length of the full run: half the simulator's default 1280x960 at 2000 px
#: (0.8 mm per pixel at the row instead of 0.4 mm): on this 2-core CPU the renderer takes ~2.5 s
#: per 1280x960 pair, and the test field has ~530 pairs. The 1-megapixel speed is measured by
#: benchmarks/stalknet_s.py. Quick runs halve it again (1.6 mm per pixel).
FULL_SIZE, FULL_FOCAL_PX = (640, 480), 1000.0
QUICK_SIZE, QUICK_FOCAL_PX = (320, 240), 500.0
#: Labelled snips of the snip FCN (the paper: ~100) and whole images of the whole-image FCN (the
#: paper: ~250 stalks, about 30 of our images).
SNIPS, WHOLE_IMAGES = 100, 30
#: A counted stalk is matched to the nearest true stalk within this distance of its 12 in point
#: along the row and across it (m).
MATCH_RADIUS_M, MATCH_ACROSS_M = 0.03, 0.1
#: Training epochs (full, quick): 3 epochs of ~390 images are ~590 iterations, ~22 min per
#: detector on this 2-core CPU.
DETECTOR_EPOCHS, QUICK_DETECTOR_EPOCHS = 3, 2
SEGMENTER_EPOCHS, QUICK_SEGMENTER_EPOCHS = 20, 2
#: RPN proposals kept after NMS at test time (ours; the paper: 2000).
TEST_PROPOSALS = 300
#: Overlays written of the main run's test frames.
OVERLAY_FRAMES = 3
#: Detections kept down to this score for AP50 (the precision-recall curve needs the low-scoring
#: boxes too; counting and widths use the config's ``score_threshold``).
AP_SCORE_FLOOR = 0.05


@dataclass
class TruthMasker:
    """The ``exact_masks`` ablation: each region's mask is the rendered instance of the true stalk
    that fills most of the region's central columns."""

    episode: Path

    def __call__(self, image: NDArray[np.uint8], regions: Sequence[tuple[int, int, int, int]],
                 boxes: NDArray[np.float32], frame_index: int) -> list[NDArray[np.uint8] | str]:
        instance = read_label_png16(truth_mask_path(self.episode, INSTANCE_DIR, frame_index))
        out: list[NDArray[np.uint8] | str] = []
        for (u0, v0, u1, v1), box in zip(regions, boxes, strict=True):
            crop = instance[v0:v1, u0:u1]
            uc = int(round((box[0] + box[2]) / 2)) - u0
            half = max(1, int((box[2] - box[0]) / 4))
            centre = crop[:, max(0, uc - half):uc + half]
            ids, counts = np.unique(centre[centre > 0], return_counts=True)
            out.append((crop == ids[np.argmax(counts)]).astype(np.uint8) if ids.size else "no true stalk")
        return out


class RecordingRunner(StalkRunner):
    """The runner with a detector loaded down to :data:`AP_SCORE_FLOOR`: it keeps every frame's
    detections for AP50 and measures those scoring at least ``threshold`` (what
    ``agrivision stalks measure`` measures)."""

    def __init__(self, config: AgrivisionConfig, detector: Any, masker: Any, threshold: float) -> None:
        super().__init__(config, detector=detector, masker=masker)
        self.threshold = threshold
        self.all_detections: dict[int, Detections] = {}

    def detect(self, frame: Any) -> Detections:
        found = super().detect(frame)
        self.all_detections[frame.index] = found
        keep = found.scores >= self.threshold
        return Detections(found.boxes[keep], found.scores[keep])


class TruthBoxRunner(StalkRunner):
    """The ``exact_boxes`` ablation: the runner with each frame's true stalk boxes as detections."""

    def __init__(self, config: AgrivisionConfig, truth: StalkTruth, masker: Any) -> None:
        super().__init__(config, detector=lambda image: Detections(np.zeros((0, 4), np.float32),
                                                                   np.zeros(0, np.float32)), masker=masker)
        self.truth = truth

    def detect(self, frame: Any) -> Detections:
        boxes = self.truth.frame_boxes(frame.index).stalks
        keep = boxes.pixels >= MIN_BOX_PIXELS
        return Detections(boxes.boxes[keep].astype(np.float32), np.ones(int(keep.sum()), np.float32))


def _field_spec(ranges: int, quick: bool) -> StalkFieldSpec:
    (w, h), f = (QUICK_SIZE, QUICK_FOCAL_PX) if quick else (FULL_SIZE, FULL_FOCAL_PX)
    return StalkFieldSpec(ranges=ranges, width_px=w, height_px=h, focal_px=f)


def _config(quick: bool, rotate: bool = True) -> AgrivisionConfig:
    base = AgrivisionConfig()
    det = base.stalk_detector.model_copy(update={"rotate": rotate, "epochs": QUICK_DETECTOR_EPOCHS if quick
                                                 else DETECTOR_EPOCHS})
    (w, h) = QUICK_SIZE if quick else FULL_SIZE  # the network sees the images at their own size
    # RPN proposals kept at test time: the paper's 2000 cost ~4 s per image on this CPU (the box
    # head runs on each; benchmarks/stalknet_s.py); we keep TEST_PROPOSALS.
    det = det.model_copy(update={"min_size": min(w, h), "max_size": max(w, h), "proposals": TEST_PROPOSALS})
    seg = base.stalk_segmenter.model_copy(update={"epochs": QUICK_SEGMENTER_EPOCHS if quick
                                                  else SEGMENTER_EPOCHS})
    # SGBM at the images' own size: they are already at half (or a quarter of) 1280x960.
    count = base.stalk_count.model_copy(update={"stereo_scale": 1.0})
    return base.model_copy(update={"stalk_detector": det, "stalk_segmenter": seg, "stalk_count": count})


def _truth_points(truth: StalkTruth) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """True stalks' 12 in points ``(N, 3)`` and along-row diameters there ``(N,)`` (m)."""
    table = truth.stalks
    keep = table.is_stalk
    along = MEASURE_HEIGHT_M / table.axis[keep, 2]
    points = table.base[keep] + along[:, None] * table.axis[keep]
    return points, table.diameter_12in_m[keep, 0]


def _match(positions: NDArray[np.float64], truth_points: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index of the nearest true stalk within :data:`MATCH_RADIUS_M` along the row and
    :data:`MATCH_ACROSS_M` across it (stereo depth is less precise than an image column), -1 for none."""
    if len(positions) == 0:
        return np.zeros(0, np.int64)
    scale = np.array([1.0, MATCH_RADIUS_M / MATCH_ACROSS_M])
    d = np.linalg.norm((positions[:, None, :2] - truth_points[None, :, :2]) * scale, axis=2)
    nearest = np.argmin(d, axis=1)
    return np.where(d[np.arange(len(positions)), nearest] <= MATCH_RADIUS_M, nearest, -1)


def _range_counts(merged: Sequence[MergedStalk], truth: StalkTruth, alley_m: float) -> NDArray[np.float64]:
    """Counted stalks per true range: those within the range's extent +- half an alley."""
    x = np.array([s.position[0] for s in merged])
    return np.array([np.count_nonzero((x >= x0 - alley_m / 2) & (x <= x1 + alley_m / 2))
                     for x0, x1 in truth.ranges.x_m], dtype=np.float64)


def _image_counts(frames: Sequence[FrameStalks], camera_x: Sequence[float], truth: StalkTruth
                  ) -> NDArray[np.float64]:
    """The paper's count per range: mean detections per image over its field of view (at the
    canopy distance) times the range length, over the frames whose camera (looking across the
    row, so at the view's centre) lies in the range."""
    counts = []
    for x0, x1 in truth.ranges.x_m:
        per_m = [len(f.views) / f.field_of_view_m for f, cx in zip(frames, camera_x, strict=True)
                 if x0 <= cx <= x1 and np.isfinite(f.field_of_view_m) and f.field_of_view_m > 0]
        counts.append(np.mean(per_m) * (x1 - x0) if per_m else np.nan)
    return np.array(counts)


def score(frames: Sequence[FrameStalks], merged: Sequence[MergedStalk], truth: StalkTruth, alley_m: float,
          camera_x: Sequence[float], all_detections: dict[int, Detections] | None = None) -> dict[str, Any]:
    """Count, width and detection scores of one variant against the truth (module docstring).
    AP50 is of ``all_detections`` (frame index -> detections) where given, else of the measured
    views' boxes."""
    points, diameters = _truth_points(truth)
    true_counts = truth.ranges.stalks.astype(np.float64)
    found = _range_counts(merged, truth, alley_m)
    count = agreement(true_counts, found)
    widths = np.array([s.width_m for s in merged])
    matched = _match(np.array([s.position for s in merged]).reshape(-1, 3), points)
    ok = (matched >= 0) & np.isfinite(widths)
    width = agreement(1000 * diameters[matched[ok]], 1000 * widths[ok])
    views = [v for f in frames for v in f.views if v.status == "measured"]
    view_match = _match(np.array([v.position for v in views]).reshape(-1, 3), points)
    view_ok = view_match >= 0
    view_width = agreement(1000 * diameters[view_match[view_ok]],
                           1000 * np.array([v.width_m for v in views])[view_ok])
    if all_detections is not None:
        detections = [(all_detections[f.index].boxes.astype(np.float64), all_detections[f.index].scores)
                      for f in frames]
    else:
        detections = [(np.array([v.box for v in f.views]).reshape(-1, 4),
                       np.array([v.score for v in f.views])) for f in frames]
    true_boxes = []
    for f in frames:
        b = truth.frame_boxes(f.index).stalks
        true_boxes.append(b.boxes[b.pixels >= MIN_BOX_PIXELS])
    image_count = agreement(true_counts, _image_counts(frames, camera_x, truth))
    return {
        "count": {"r2": count["r2"], "pearson_r2": count["pearson_r2"], "mae": count["mae"],
                  "bias": count["bias"], "ranges": int(len(true_counts)),
                  "true_mean": float(true_counts.mean()), "found_total": int(found.sum()),
                  "true_total": int(true_counts.sum())},
        "width": {"mae_mm": width["mae"], "bias_mm": width["bias"], "rmse_mm": width["rmse"], "n": width["n"],
                  "counted_unmatched": int(np.count_nonzero(matched < 0))},
        "per_view_width": {"mae_mm": view_width["mae"], "bias_mm": view_width["bias"], "n": view_width["n"]},
        "image_count": {"r2": image_count["r2"], "pearson_r2": image_count["pearson_r2"],
                        "mae": image_count["mae"]},
        "detection": {"ap50": average_precision(detections, true_boxes, 0.5),
                      "boxes": int(sum(len(d[0]) for d in detections)),
                      "true_boxes": int(sum(len(t) for t in true_boxes))},
    }


def _same_field(folder: Path, spec: StalkFieldSpec, seed: int) -> bool:
    """Whether ``folder`` holds a complete episode of ``spec`` and ``seed`` (rendering the test field
    takes minutes: a rerun keeps it)."""
    import yaml

    from agrivision.io.runs import is_complete_run

    scene = folder / "scene.yaml"
    if not (is_complete_run(folder) and scene.is_file()):
        return False
    try:
        saved = yaml.safe_load(scene.read_text(encoding="utf-8"))
        return bool(saved["seed"] == seed and StalkFieldSpec.model_validate(saved["spec"]) == spec)
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        return False


def _measure(runner: StalkRunner, episode: Path, out: Path | None = None
             ) -> tuple[list[FrameStalks], list[MergedStalk], list[RangeCount], float]:
    source = runner.source(episode)
    frames: list[FrameStalks] = []
    started = time.perf_counter()
    for frame, result in runner.run_frames(source):
        frames.append(result)
        if out is not None and len(frames) <= OVERLAY_FRAMES:
            write_image(out / f"overlay_{result.name}.png", frame_overlay(frame.image("rgb"), result))
    seconds = (time.perf_counter() - started) / max(1, len(frames))
    merged, ranges = runner.summarise(frames)
    return frames, merged, ranges, seconds


def _kept_checkpoint(path: Path, onnx_path: Path, task: str, config: Any, kept_field: bool,
                     meta: dict[str, Any]) -> bool:
    """Whether an earlier run left a model of ``task`` trained with ``config`` on the same
    (kept) training field, with ``meta`` among its metadata, and its ONNX export (training takes
    tens of minutes: a rerun keeps it)."""
    from agrivision.errors import DataFormatError
    from agrivision.stalks.checkpoint import read_checkpoint

    if not (kept_field and path.is_file() and onnx_path.is_file()):
        return False
    try:
        ckpt = read_checkpoint(path, task)
    except DataFormatError:
        return False
    saved = ckpt.get("meta") or {}
    return bool(ckpt["config"] == config.model_dump(mode="json")
                and all(saved.get(k) == v for k, v in meta.items()))


def run(out: str | Path, quick: bool = False, seed: int = 0, detector_model: str | None = None
        ) -> Iterator[str]:
    """Train, test, score and write ``metrics.json`` (module docstring); yields progress lines."""
    from agrivision.stalks.detector import export_detector_onnx, load_detector, train_detector
    from agrivision.stalks.snips import export_segmenter_onnx, load_stalk_segmenter, train_snip_segmenter

    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    out = check_output(Path(out))
    config = _config(quick)
    if detector_model is not None:
        config = config.model_copy(update={"stalk_detector": config.stalk_detector.model_copy(
            update={"model": detector_model})})
    fields, kept = {}, set()
    for name, ranges, field_seed in (("train_field", QUICK_TRAIN_RANGES if quick else TRAIN_RANGES, seed),
                                     ("test_field", QUICK_TEST_RANGES if quick else TEST_RANGES, seed + 1000)):
        fields[name] = out / name
        field_spec = _field_spec(ranges, quick)
        if _same_field(out / name, field_spec, field_seed):
            kept.add(name)
            yield f"kept {name}: the same {ranges} ranges simulated by an earlier run"
            continue
        t0 = time.perf_counter()
        summary = simulate_stalk_field(field_spec, out / name, seed=field_seed, overwrite=True)
        yield f"simulated {name}: {ranges} ranges, {summary.frames} frames ({time.perf_counter() - t0:.0f} s)"
    train, test = fields["train_field"], fields["test_field"]
    kept_train = "train_field" in kept
    spec = _field_spec(1, quick)
    models = out / "models"
    models.mkdir(exist_ok=True)

    images, boxes = detector_set([train], config=config)
    timings: dict[str, float] = {}
    detectors = {}
    for variant, rotate in (("rotated", True), ("unrotated", False)):
        det_cfg = config.stalk_detector.model_copy(update={"rotate": rotate})
        ckpt, onnx_file = models / f"detector_{variant}.pt", models / f"detector_{variant}.onnx"
        if _kept_checkpoint(ckpt, onnx_file, DETECTOR_TASK, det_cfg, kept_train, {"train_images": len(images)}):
            detectors[variant] = onnx_file
            yield f"kept the {variant} detector trained by an earlier run on the same field"
            continue
        t0 = time.perf_counter()
        result = train_detector(images, boxes, det_cfg, ckpt)
        timings[f"train_detector_{variant}_s"] = time.perf_counter() - t0
        detectors[variant] = export_detector_onnx(ckpt, onnx_file)
        yield (f"trained the {variant} detector on {len(images)} images, {sum(len(b) for b in boxes)} boxes "
               f"({result['iterations']} iterations, {timings[f'train_detector_{variant}_s']:.0f} s)")
    seg = config.stalk_segmenter
    snips, snip_masks = snip_set([train], SNIPS, seg.pad_px, seg.seed, config)
    whole, whole_masks = whole_image_set([train], WHOLE_IMAGES, config)
    onnx_files = {}
    for name, task, inputs, masks in (("snip_fcn", SNIP_SEGMENTER_TASK, snips, snip_masks),
                                      ("image_fcn", IMAGE_SEGMENTER_TASK, whole, whole_masks)):
        ckpt, onnx_file = models / f"{name}.pt", models / f"{name}.onnx"
        onnx_files[name] = onnx_file
        if _kept_checkpoint(ckpt, onnx_file, task, seg, kept_train, {"snips": len(inputs)}):
            yield f"kept the {task} trained by an earlier run on the same field"
            continue
        t0 = time.perf_counter()
        train_snip_segmenter(inputs, masks, seg, ckpt, task=task)
        export_segmenter_onnx(ckpt, onnx_file, task=task)
        timings[f"train_{name}_s"] = time.perf_counter() - t0
        yield f"trained the {task} on {len(inputs)} {'snips' if name == 'snip_fcn' else 'images'}"
    snip_onnx, image_onnx = onnx_files["snip_fcn"], onnx_files["image_fcn"]

    truth = read_stalk_truth(test)
    snip_seg = load_stalk_segmenter(snip_onnx, backend="onnx", task=SNIP_SEGMENTER_TASK)
    image_seg = load_stalk_segmenter(image_onnx, backend="onnx", task=IMAGE_SEGMENTER_TASK)
    threshold = config.stalk_detector.score_threshold
    rotated = load_detector(detectors["rotated"], backend="onnx", score_threshold=AP_SCORE_FLOOR)
    unrotated = load_detector(detectors["unrotated"], backend="onnx", score_threshold=AP_SCORE_FLOOR)
    snip_masker = SnipMasker(snip_seg, seg.min_snip_px)
    runners: dict[str, StalkRunner] = {
        "main": RecordingRunner(config, rotated, snip_masker, threshold),
        "unrotated": RecordingRunner(config, unrotated, snip_masker, threshold),
        "whole_image_fcn": RecordingRunner(config, rotated, ImageMasker(image_seg), threshold),
        "exact_masks": RecordingRunner(config, rotated, TruthMasker(test), threshold),
        "exact_boxes": TruthBoxRunner(config, truth, TruthMasker(test)),
    }
    metrics: dict[str, Any] = {"ablation": {}}
    for name, runner in runners.items():
        frames, merged, ranges, seconds = _measure(runner, test, out if name == "main" else None)
        scores = score(frames, merged, truth, spec.alley_m, runner.camera_x_m,
                       runner.all_detections if isinstance(runner, RecordingRunner) else None)
        scores["seconds_per_image"] = seconds
        scores["frames"] = {"used": len(frames), "skipped": len(runner.skipped)}
        if name == "main":
            metrics.update(scores)
            no_merge = {"count": {"r2": scores["image_count"]["r2"],
                                  "pearson_r2": scores["image_count"]["pearson_r2"],
                                  "mae": scores["image_count"]["mae"]},
                        "width": {"mae_mm": scores["per_view_width"]["mae_mm"],
                                  "bias_mm": scores["per_view_width"]["bias_mm"]}}
            metrics["ablation"]["no_merge"] = no_merge
            _write_tables(out, merged, ranges, truth)
        else:
            metrics["ablation"][name] = scores
        yield (f"{name}: count R^2 {scores['count']['r2']:.3f} (MAE {scores['count']['mae']:.2f}), width MAE "
               f"{scores['width']['mae_mm']:.2f} mm (n {scores['width']['n']}), AP50 "
               f"{scores['detection']['ap50']:.3f}, {seconds:.2f} s per image")
    metrics.update(quick=quick, seed=seed, timings_s=timings, detector=config.stalk_detector.model,
                   segmenter=seg.model, image_size=[spec.width_px, spec.height_px], focal_px=spec.focal_px,
                   train_ranges=QUICK_TRAIN_RANGES if quick else TRAIN_RANGES,
                   test_ranges=len(truth.ranges.stalks), train_images=len(images),
                   train_boxes=int(sum(len(b) for b in boxes)), snips=len(snips),
                   whole_images=len(whole), onnx_runtime=True)
    write_results(out, metrics, config, experiment="stalknet")
    yield (f"count R^2 {metrics['count']['r2']:.3f}, width MAE {metrics['width']['mae_mm']:.2f} mm, AP50 "
           f"{metrics['detection']['ap50']:.3f}; wrote {out / 'metrics.json'}")


def _write_tables(out: Path, merged: Sequence[MergedStalk], ranges: Sequence[RangeCount],
                  truth: StalkTruth) -> None:
    from agrivision.stalks.runner import RANGE_COLUMNS, STALK_COLUMNS, range_rows, stalk_rows

    def table(columns: Sequence[str], rows: list[dict[str, Any]]) -> str:
        return "\n".join([",".join(columns)] + [",".join(str(r[c]) for c in columns) for r in rows]) + "\n"

    write_text_atomic(out / "stalks.csv", table(STALK_COLUMNS, stalk_rows(merged)))
    write_text_atomic(out / "ranges.csv", table(RANGE_COLUMNS, range_rows(ranges)))


__all__ = ["run", "score", "RecordingRunner", "TruthMasker", "TruthBoxRunner"]
