"""StalkNet speed: seconds per stereo pair of the whole pipeline on this CPU, ONNX Runtime vs torch
(Baweja et al. 2017: 0.43 s per image on a GTX 970; goal here: <= 0.43 s per 1-megapixel pair
with ONNX Runtime on the CPU).

A one-range simulated field (``agrivision.sim.stalkfield``, 1280x960 by default: 1.2 MP) gives
the stereo frames; they are read into memory once, so bag reading is not timed. Each frame goes
through :class:`agrivision.stalks.runner.StalkRunner` (the runner of ``agrivision stalks
measure``): SGBM depth at the configured scale, ground plane, Faster R-CNN, the snip FCN on every
box's band, widths. Timed per backend, median over the frames after one warm-up frame:

* ``onnx``: both networks exported (``export_detector_onnx`` / ``export_segmenter_onnx``) and
  run by ONNX Runtime with ``--threads`` intra-op threads: the goal's configuration;
* ``torch``: the same checkpoints in torch (``torch.set_num_threads(--threads)``): the baseline.

Stage medians (SGBM depth, detector, snip FCN on the frame's boxes) are reported beside the
totals. Networks: ``--models DIR`` takes ``detector_rotated.pt`` and ``snip_fcn.pt`` from an
``agrivision experiment stalknet`` run; without it randomly initialised networks are used with
the detector's score threshold at 0 and ``--boxes`` detections kept per image (about a frame's
stalks), so every stage runs on as many boxes as a trained model would give.

    .venv/bin/python benchmarks/stalknet_s.py [--models out/stalknet/models] [--frames 6] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from timing import cpu_name

from agrivision.config import AgrivisionConfig
from agrivision.sim.stalkfield import StalkFieldSpec, simulate_stalk_field
from agrivision.sources.frames import Frame
from agrivision.stalks.checkpoint import DETECTOR_TASK, SNIP_SEGMENTER_TASK, save_checkpoint
from agrivision.stalks.detector import build_detector, export_detector_onnx, load_detector
from agrivision.stalks.measure import stereo_depth
from agrivision.stalks.runner import SnipMasker, StalkRunner
from agrivision.stalks.snips import build_stalk_segmenter, export_segmenter_onnx, load_stalk_segmenter

GOAL_S = 0.43  # the paper's seconds per image, on a GPU


def _random_networks(folder: Path, config: AgrivisionConfig, boxes: int, proposals: int) -> tuple[Path, Path]:
    det_cfg = config.stalk_detector.model_copy(update={"max_detections": boxes, "score_threshold": 0.0,
                                                       "proposals": proposals})
    torch.manual_seed(0)
    detector = save_checkpoint(folder / f"detector_{proposals}.pt", DETECTOR_TASK,
                               det_cfg.model_dump(mode="json"), build_detector(det_cfg).state_dict())
    segmenter = save_checkpoint(folder / "snip_fcn.pt", SNIP_SEGMENTER_TASK,
                                config.stalk_segmenter.model_dump(mode="json"),
                                build_stalk_segmenter(config.stalk_segmenter).state_dict())
    return detector, segmenter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=Path, default=None)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--boxes", type=int, default=10)
    parser.add_argument("--proposals", default="2000,300",
                        help="RPN proposals kept at test time, one run each (random networks only; the "
                             "paper's 2000, and fewer for speed)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=960)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = AgrivisionConfig()
    result: dict[str, object] = {"image": f"{args.width}x{args.height}",
                                 "megapixels": args.width * args.height / 1e6, "threads": args.threads,
                                 "cpu": cpu_name(), "torch": torch.__version__, "goal_s": GOAL_S,
                                 "stereo_scale": config.stalk_count.stereo_scale}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        spec = StalkFieldSpec(ranges=1, width_px=args.width, height_px=args.height,
                              focal_px=2000.0 * args.width / 1280)
        simulate_stalk_field(spec, folder / "field", seed=0)
        if args.models is not None:
            setups = {"trained": (args.models / "detector_rotated.pt", args.models / "snip_fcn.pt", None)}
            result["networks"] = f"trained ({args.models})"
        else:
            setups = {}
            for proposals in (int(p) for p in args.proposals.split(",")):
                det_pt, seg_pt = _random_networks(folder, config, args.boxes, proposals)
                setups[f"proposals_{proposals}"] = (det_pt, seg_pt, 0.0)
            result["networks"] = f"random weights, {args.boxes} boxes per image"
        runner = StalkRunner(config, detector=None, masker=None)  # type: ignore[arg-type]
        source = runner.source(folder / "field")
        frames: list[Frame] = [f for k, f in enumerate(source) if 2 <= k < 3 + args.frames]  # stalks in view
        for setup, (det_pt, seg_pt, threshold) in setups.items():
            det_onnx = export_detector_onnx(det_pt, folder / f"{setup}_detector.onnx")
            seg_onnx = export_segmenter_onnx(seg_pt, folder / f"{setup}_snip_fcn.onnx",
                                             task=SNIP_SEGMENTER_TASK)
            for backend, det_path, seg_path in (("onnx", det_onnx, seg_onnx), ("torch", det_pt, seg_pt)):
                result[f"{setup}.{backend}"] = _time_backend(runner, frames, config, backend, det_path,
                                                             seg_path, threshold, args.threads)
    result["meets_goal_onnx"] = {k.rsplit(".", 1)[0]: v["s_per_pair"] <= GOAL_S  # type: ignore[index]
                                 for k, v in result.items() if k.endswith(".onnx")}
    print(json.dumps(result, indent=2))


def _time_backend(runner: StalkRunner, frames: list[Frame], config: AgrivisionConfig, backend: str,
                  det_path: Path, seg_path: Path, threshold: float | None, threads: int) -> dict[str, float]:
    """Median seconds of the whole runner and of its stages per frame (the first frame: warm-up)."""
    detector = load_detector(det_path, backend=backend, num_threads=threads, score_threshold=threshold)
    segmenter = load_stalk_segmenter(seg_path, backend=backend, task=SNIP_SEGMENTER_TASK, num_threads=threads)
    runner.detector, runner.masker = detector, SnipMasker(segmenter, config.stalk_segmenter.min_snip_px)
    totals, depth_s, detect_s, snip_s, boxes = [], [], [], [], []
    for k, frame in enumerate(frames):
        left, right = frame.image("rgb"), frame.image("right")
        t0 = time.perf_counter()
        results = list(runner.run([frame]))
        t1 = time.perf_counter()
        stereo_depth(left, right, frame.camera("rgb"), runner.baseline_m or 0.1, config.stalk_count,
                     config.stereo)
        t2 = time.perf_counter()
        found = detector(left)
        t3 = time.perf_counter()
        snips = [left[int(b[1]):int(b[3]), int(b[0]):int(b[2])] for b in found.boxes]
        snips = [s for s in snips if min(s.shape[:2]) >= config.stalk_segmenter.min_snip_px]
        if snips:
            segmenter(snips)
        t4 = time.perf_counter()
        if k == 0:
            continue  # warm-up: thread pools, lazy initialisation
        totals.append(t1 - t0)
        depth_s.append(t2 - t1)
        detect_s.append(t3 - t2)
        snip_s.append(t4 - t3)
        boxes.append(len(results[0].views) if results else 0)
    return {"s_per_pair": statistics.median(totals), "sgbm_depth_s": statistics.median(depth_s),
            "detector_s": statistics.median(detect_s), "snip_fcn_whole_boxes_s": statistics.median(snip_s),
            "boxes_per_image": float(np.median(boxes)), "frames": len(totals)}


if __name__ == "__main__":
    main()
