"""Seed 3's width back end on a simulated sorghum range, against the exact stalk diameters.

A stereo camera drives along one 7 ft range at 0.8 m (seed 3 Sec. 4.1) and takes a pair every
``VIEW_STEP_M``; each stalk is measured in the view where its 12 in (30.48 cm) point is nearest
the image centre. The stalk's mask is the renderer's instance mask (standing in for Faster
R-CNN + FCN, which are not built yet) cut to a band of ``BAND_HALF_M`` around 12 in, as the
paper's widths were taken there; :func:`agrivision.stalks.width.stalk_width` measures it
with the SGBM depth and, to separate the two error sources, with the renderer's true depth.
Scored against the true diameter at 12 in: mean absolute error (the paper's 2.76 mm against
callipers), bias, and the share of stalks in view that could be measured.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from agrivision.config import AgrivisionConfig, StereoConfig
from agrivision.errors import ConfigError
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry.camera import PinholeCamera
from agrivision.geometry.stereo import depth_from_disparity
from agrivision.io.atomic import write_text_atomic
from agrivision.io.masks import write_image
from agrivision.sim.render import Lighting, Renderer, SensorModel
from agrivision.sim.stalkplot import (
    MEASURE_HEIGHT_M,
    StalkPlot,
    StalkPlotSpec,
    build_stalk_plot,
    project_points,
    side_camera_pose,
)
from agrivision.stalks.stereo import disparity_sgbm, disparity_window
from agrivision.stalks.width import stalk_width

#: Camera: distance to the row (paper: ~0.8 m), height, downward pitch, stereo baseline (ours).
DISTANCE_M, CAMERA_HEIGHT_M, PITCH_DOWN_DEG, BASELINE_M = 0.8, 0.4, 10.0, 0.1
#: Full run: 1280x960 at 2000 px focal length, 0.4 mm per pixel at 0.8 m (the paper's 9 MP,
#: 8 mm lens resolves ~0.35 mm); quick: half of both.
FULL_SIZE, FULL_FOCAL_PX = (1280, 960), 2000.0
#: Depths the robot can meet (m): they set SGBM's disparity search range.
WORKING_RANGE_M = (0.5, 1.5)
#: Pairs are taken every this far along the range (m).
VIEW_STEP_M = 0.2
#: Half height of the measuring band around 12 in (m).
BAND_HALF_M = 0.05
#: Stalks with fewer visible mask pixels than this in the band count as occluded.
MIN_BAND_PIXELS = 50


def _camera(quick: bool) -> PinholeCamera:
    scale = 0.5 if quick else 1.0
    w, h = int(FULL_SIZE[0] * scale), int(FULL_SIZE[1] * scale)
    f = FULL_FOCAL_PX * scale
    return PinholeCamera(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)


def search_range(focal_px: float, baseline_m: float, depth_range_m: tuple[float, float],
                 base: StereoConfig) -> StereoConfig:
    """SGBM's disparity window for depths ``depth_range_m`` (near, far)."""
    near, far = depth_range_m
    return disparity_window(focal_px * baseline_m / far, focal_px * baseline_m / near, base)


def _band(camera: PinholeCamera, pose, plot: StalkPlot, k: int) -> tuple[int, int] | None:
    """Image rows (top, bottom) of stalk ``k`` between 12 in +- BAND_HALF_M, or None off-image."""
    rows = []
    for h in (MEASURE_HEIGHT_M + BAND_HALF_M, MEASURE_HEIGHT_M - BAND_HALF_M):
        uv = project_points(camera, pose, plot.point_at(h)[k:k + 1])[0]
        if not np.all(np.isfinite(uv)):
            return None
        rows.append(int(round(uv[1])))
    top, bottom = max(0, rows[0]), min(camera.height - 1, rows[1])
    return (top, bottom) if bottom > top else None


def _snip(instance: NDArray[np.int32], k: int, band: tuple[int, int]
          ) -> tuple[NDArray[np.uint8], tuple[int, int]] | None:
    """Stalk ``k``'s visible pixels in the band rows, cut to their columns (+2 px), and the
    snip's origin; None when fewer than MIN_BAND_PIXELS are visible."""
    top, bottom = band
    rows = instance[top:bottom + 1] == k + 1
    if rows.sum() < MIN_BAND_PIXELS:
        return None
    cols = np.flatnonzero(rows.any(axis=0))
    u0, u1 = max(0, cols[0] - 2), min(instance.shape[1] - 1, cols[-1] + 2)
    return rows[:, u0:u1 + 1].astype(np.uint8), (int(u0), int(top))


def run(out: str | Path, quick: bool = False, seed: int = 0) -> Iterator[str]:
    """Measure every stalk of one simulated range; yields progress; writes metrics.json, the
    config, per-stalk widths (widths.csv), a truth-vs-measured plot and the middle view with
    its measured segments (view_overlay.png)."""
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    out = check_output(Path(out))
    config = AgrivisionConfig()
    spec = StalkPlotSpec()
    plot = build_stalk_plot(spec, seed)
    camera = _camera(quick)
    stereo = search_range(camera.fx, BASELINE_M, WORKING_RANGE_M, config.stereo)
    renderer = Renderer(plot.scene)
    rng = np.random.default_rng(seed)
    truth_d = plot.diameter_at(MEASURE_HEIGHT_M)
    xs = np.arange(-spec.length_m / 2, spec.length_m / 2 + 1e-9, VIEW_STEP_M)
    view_of = _assign_views(camera, plot, xs)
    shown_view = len(xs) // 2
    rows: list[dict[str, float | int | str]] = []
    for i, x in enumerate(xs):
        stalks = sorted(k for k, view in view_of.items() if view == i)
        if not stalks:
            continue
        pose = side_camera_pose(DISTANCE_M, CAMERA_HEIGHT_M, PITCH_DOWN_DEG, float(x))
        left, right = renderer.render_stereo(camera, pose, BASELINE_M, Lighting(), SensorModel(), rng)
        depths = {"sgbm": depth_from_disparity(disparity_sgbm(left.rgb, right.rgb, stereo), camera.fx,
                                               BASELINE_M),
                  "true_depth": np.where(left.depth > 0, left.depth, np.nan).astype(np.float32)}
        drawn: list[tuple[NDArray[np.float64], float, float]] = []
        for k in stalks:
            row: dict[str, float | int | str] = {"stalk": k + 1, "view_x_m": round(float(x), 3),
                                                 "truth_mm": 1000 * float(truth_d[k])}
            band = _band(camera, pose, plot, k)
            snip = _snip(left.instance_id, k, band) if band else None
            if snip is None:
                row["status"] = "occluded"
            else:
                mask, origin = snip
                for name, depth in depths.items():
                    result = stalk_width(mask, depth, camera, config.stalk_width, origin=origin)
                    row[f"{name}_mm"] = 1000 * result.width_m if result else float("nan")
                    if name == "sgbm" and result is not None:
                        drawn.append((result.segment.ends, float(row["sgbm_mm"]), float(row["truth_mm"])))
                row["status"] = "measured" if np.isfinite(float(row["sgbm_mm"])) else "no width"
            rows.append(row)
        if i == shown_view:
            write_image(out / "view_overlay.png", _overlay(left.rgb, depths["sgbm"], drawn))
        yield f"view {i + 1}/{len(xs)} at x = {x:+.2f} m: {len(stalks)} stalks"
    metrics = _score(rows)
    metrics.update(quick=quick, seed=seed, image_size=[camera.width, camera.height], focal_px=camera.fx,
                   baseline_m=BASELINE_M, distance_m=DISTANCE_M, stalks_in_range=plot.n_stalks,
                   min_disparity_px=stereo.min_disparity_px, num_disparities=stereo.num_disparities)
    _write_csv(out / "widths.csv", rows)
    _plot(out / "widths.png", rows)
    write_results(out, metrics, config, experiment="stalk_width")
    yield (f"{metrics['measured']} of {metrics['in_view']} stalks measured; MAE "
           f"{metrics['sgbm']['mae_mm']:.2f} mm with SGBM depth, {metrics['true_depth']['mae_mm']:.2f} mm "
           f"with true depth; wrote {out / 'metrics.json'}")


def _assign_views(camera: PinholeCamera, plot: StalkPlot, xs: NDArray[np.float64]) -> dict[int, int]:
    """Stalk index -> the view (index into ``xs``) where its 12 in point is nearest the image
    centre column; stalks never in view are left out."""
    centre_u = (camera.width - 1) / 2
    best: dict[int, tuple[int, float]] = {}
    for i, x in enumerate(xs):
        pose = side_camera_pose(DISTANCE_M, CAMERA_HEIGHT_M, PITCH_DOWN_DEG, float(x))
        u = project_points(camera, pose, plot.point_at(MEASURE_HEIGHT_M))[:, 0]
        for k in np.flatnonzero(np.isfinite(u) & (u >= 0) & (u < camera.width)):
            off = abs(float(u[k]) - centre_u)
            if int(k) not in best or off < best[int(k)][1]:
                best[int(k)] = (i, off)
    return {k: view for k, (view, _) in best.items()}


def _score(rows: list[dict[str, float | int | str]]) -> dict[str, Any]:
    measured = [r for r in rows if r["status"] == "measured"]
    metrics: dict[str, Any] = {"in_view": len(rows), "measured": len(measured),
                                  "occluded": sum(r["status"] == "occluded" for r in rows),
                                  "no_width": sum(r["status"] == "no width" for r in rows)}
    truth = np.array([float(r["truth_mm"]) for r in measured])
    for name in ("sgbm", "true_depth"):
        est = np.array([float(r[f"{name}_mm"]) for r in measured])
        ok = np.isfinite(est)
        err = est[ok] - truth[ok]
        ss_tot = float(np.sum((truth[ok] - truth[ok].mean()) ** 2)) if ok.sum() > 1 else float("nan")
        metrics[name] = {
            "mae_mm": float(np.mean(np.abs(err))) if err.size else float("nan"),
            "bias_mm": float(np.mean(err)) if err.size else float("nan"),
            "rmse_mm": float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan"),
            "r2": 1.0 - float(np.sum(err ** 2)) / ss_tot if ss_tot and np.isfinite(ss_tot) else float("nan"),
            "n": int(ok.sum()),
        }
    return metrics


def _overlay(rgb: NDArray[np.uint8], depth: NDArray[np.float32],
             drawn: list[tuple[NDArray[np.float64], float, float]]) -> NDArray[np.uint8]:
    """The left image with each measured width segment (magenta), its width (white) and the
    truth (yellow) in mm, beside the SGBM depth (near bright, no match black)."""
    image = np.ascontiguousarray(rgb.copy())
    for ends, measured, truth in drawn:
        (u0, v0), (u1, v1) = np.rint(ends).astype(int)
        cv2.line(image, (int(u0), int(v0)), (int(u1), int(v1)), (255, 0, 255), 2)
        cv2.putText(image, f"{measured:.1f}", (int(u0) - 6, int(v0) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1)
        cv2.putText(image, f"{truth:.1f}", (int(u0) - 6, int(v0) + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 0), 1)
    near, far = WORKING_RANGE_M
    grey = np.clip((far - np.nan_to_num(depth, nan=far)) / (far - near) * 255, 0, 255).astype(np.uint8)
    return np.concatenate([image, np.dstack([grey] * 3)], axis=1)


def _write_csv(path: Path, rows: list[dict[str, float | int | str]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, ["stalk", "view_x_m", "status", "truth_mm", "sgbm_mm", "true_depth_mm"],
                            lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: f"{v:.3f}" if isinstance(v, float) else v for k, v in r.items()} for r in rows)
    write_text_atomic(path, buffer.getvalue())


def _plot(path: Path, rows: list[dict[str, float | int | str]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = [r for r in rows if r["status"] == "measured"]
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    t = [float(r["truth_mm"]) for r in measured]
    for name, colour in (("sgbm", "tab:blue"), ("true_depth", "tab:orange")):
        ax.scatter(t, [float(r[f"{name}_mm"]) for r in measured], s=14, color=colour,
                   label="SGBM depth" if name == "sgbm" else "true depth")
    if t:
        lim = (min(t) - 3, max(t) + 3)
        ax.plot(lim, lim, "k--", lw=0.8)
    ax.set_xlabel("true diameter at 12 in (mm)")
    ax.set_ylabel("measured width (mm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
