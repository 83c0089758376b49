"""Closed-loop row following in the simulator (issue 5): render, segment, guide, steer, move.

The robot drives along the middle row of a curved strawberry field on rolling terrain
(preset ``strawberry-hills``: 1 m bend over a 60 m wavelength, 0.25 m hills over 12 m) from
camera images alone:

1. **render** the RGB image from the true pose: base x, y, yaw from the robot's state, z from
   the terrain height at the base origin, roll and pitch from the heights under the wheels
   (:func:`agrivision.sim.trajectory.terrain_attitude`), the camera on seed 1's mount;
2. **segment** it with a pluggable ``segmenter(rgb) -> (h, w) uint8 mask`` (classes 0
   background, 1 crop, 2 lane; any resolution). The default is purely image-based and
   classical: Excess Green with Otsu's threshold, crop (1) where vegetation, 0 elsewhere. The
   CNN of issue 5 items 1-3 plugs in here;
3. **guide**: :class:`GuidanceEstimator` with the camera scaled to the mask size;
4. **steer**: :class:`agrivision.rowfollow.control.SteeringController` (Stanley yaw rate);
5. **move**: a unicycle ``(x, y, yaw)`` at ``speed`` for one camera period (6 fps), exact
   arc integration in the horizontal field plane (slopes do not shorten the step; no wheel
   slip; the command acts at once: no processing latency).

Truth per frame: the cross-track error is the signed distance of the base origin from the
followed row's centre line (the nearest point on the exact curve
``RowLayout.centerline_y``; > 0 left of it), the heading error the base yaw minus the row
direction at that point. Metrics over all frames (the start transient included) and, under
``after_settling``, from ``SETTLING_M`` on.

Measured (seed 0, default ExG + Otsu segmenter projected at ``EXG_PLANE_HEIGHT_M``, Stanley
defaults of :class:`ControlConfig`): full (50 m, 640x480, ~4.5 min on 2 cores) cross-track
RMS 2.9 cm (2.7 cm after 5 m), max 10.3 cm (the start), heading RMS 1.3 deg, 54 of 601 frames
without an estimate (hill crests, where the far rows merge in the mask). The guidance
estimates themselves are off by 4.5 cm / 1.9 deg on average: the fitted line is a chord of
the curved row ahead. With the renderer's true crop class as the mask (an ideal segmenter,
a diagnostic only, projected onto the ground) the full run gives RMS 2.1 cm. docs/experiments.md
has the other variants (depth attitude, parabola row model, the CNN).

Outputs: ``metrics.json`` (``cross_track_rms_m``, ``cross_track_max_m``, ``heading_rms_deg``,
``frames``, ``no_estimate_frames``, ``row_length_m`` ...), ``config.yaml``, ``path.csv``
and ``closed_loop.png`` (top view of the driven path over the row centre lines, and the
cross-track error along the row).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from agrivision.config import AgrivisionConfig, CameraConfig, GuidanceConfig, RowFilterConfig
from agrivision.croplines.vegetation import exg, threshold_global
from agrivision.errors import ConfigError
from agrivision.experiments.common import check_output, write_results
from agrivision.geometry import SE3
from agrivision.geometry.transforms import wrap_angle
from agrivision.rowfollow.control import ControlConfig, SteeringController
from agrivision.rowfollow.guidance import GuidanceEstimator, RowKalmanFilter, attitude_from_depth
from agrivision.sim.field import build_field
from agrivision.sim.presets import get_preset
from agrivision.sim.render import Renderer
from agrivision.sim.terrain import RowLayout
from agrivision.sim.trajectory import terrain_attitude

Segmenter = Callable[[NDArray[np.uint8]], NDArray[np.uint8]]

PRESET = "strawberry-hills"
#: Drive start (m along the row from its entry end) and the row length kept beyond the end of
#: the drive so the camera (which sees about 4 m ahead) never looks into the headland.
START_X_M = 2.0
END_MARGIN_M = 5.0
#: Drive length: the full run follows a 50 m row; quick runs 12 m at 160x120 pixels.
FULL_DISTANCE_M = 50.0
QUICK_DISTANCE_M = 12.0
QUICK_IMAGE = (160, 120)
#: Initial pose error, so convergence shows: 0.1 m left of the row, turned 3 deg left.
INITIAL_OFFSET_M = 0.1
INITIAL_HEADING_DEG = 3.0
#: Metrics under ``after_settling`` skip the first metres of the drive.
SETTLING_M = 5.0
#: Height (m) of the plane the Excess Green mask's row edges are projected onto: ExG sees the
#: visible leaves, whose edges hang over the sides of the 0.15 m beds, not the footprint on the
#: ground. Chosen on a 20 m drive at 320x240 (seed 0): after-settling cross-track RMS 1.90 /
#: 1.81 / 1.92 cm at 0.15 / 0.25 / 0.35 m, 2.17 cm projecting onto the ground. A CNN trained on
#: seed 1's footprint labels segments the footprint: use 0 with it.
EXG_PLANE_HEIGHT_M = 0.25


def exg_otsu_segmenter(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Classical segmenter: crop (1) where Excess Green exceeds its Otsu threshold, else 0.

    On the strawberry presets ExG is about 0.4 on leaves, 0.03 on straw and below 0 on soil
    and sky, so one Otsu threshold separates leaves from everything else."""
    return threshold_global(exg(rgb)).astype(np.uint8)


def cross_track(layout: RowLayout, row: int, x: float, y: float) -> tuple[float, float]:
    """Signed distance (m, > 0 left of the row in +x travel) of ``(x, y)`` from row ``row``'s
    centre line, and the row direction (rad) at the nearest centre-line point."""
    def sq(xf: float) -> float:
        return (x - xf) ** 2 + (y - float(layout.centerline_y(row, xf))) ** 2

    res = minimize_scalar(sq, bounds=(x - 1.0, x + 1.0), method="bounded",
                          options={"xatol": 1e-10})
    xf = float(res.x)
    heading = float(layout.heading(xf))
    # Signed along the left normal of the centre line's tangent.
    d = -math.sin(heading) * (x - xf) + math.cos(heading) * (y - float(layout.centerline_y(row, xf)))
    return d, heading


def unicycle_step(x: float, y: float, yaw: float, speed: float, yaw_rate: float,
                  dt: float) -> tuple[float, float, float]:
    """Exact unicycle motion over ``dt`` at constant ``speed`` (m/s) and ``yaw_rate`` (rad/s)."""
    if abs(yaw_rate) < 1e-9:
        return x + speed * dt * math.cos(yaw), y + speed * dt * math.sin(yaw), yaw
    new_yaw = yaw + yaw_rate * dt
    r = speed / yaw_rate
    return (x + r * (math.sin(new_yaw) - math.sin(yaw)),
            y - r * (math.cos(new_yaw) - math.cos(yaw)), new_yaw)


def run(out: str | Path, quick: bool = False, seed: int = 0, segmenter: Segmenter | None = None,
        *, distance_m: float | None = None, image_size: tuple[int, int] | None = None,
        field_overrides: dict[str, Any] | None = None, control: ControlConfig | None = None,
        guidance: GuidanceConfig | None = None, row_filter: RowFilterConfig | None = None,
        initial_offset_m: float = INITIAL_OFFSET_M,
        initial_heading_deg: float = INITIAL_HEADING_DEG,
        depth_attitude: bool = False) -> Iterator[str]:
    """Drive the closed loop into ``out``; yields progress lines; writes metrics.json.

    Args:
        out: output folder.
        quick: 12 m at 160x120 pixels instead of 50 m at 640x480.
        seed: field and sensor-noise seed.
        segmenter: ``rgb (H, W, 3) uint8 -> (h, w) uint8`` class mask (0 background, 1 crop,
            2 lane); None = :func:`exg_otsu_segmenter`.
        distance_m, image_size, field_overrides: narrow the run (tests); ``image_size`` is
            ``(width, height)``, ``field_overrides`` are FieldSpec fields on top of the preset.
        control, guidance: stage configs (defaults: :class:`ControlConfig`; GuidanceConfig
            with ``plane_height_m`` :data:`EXG_PLANE_HEIGHT_M` for the default segmenter, 0
            for a given one).
        row_filter: with ``enabled=True``, the guidance estimates pass through
            :class:`RowKalmanFilter` before steering (default: off, per-frame estimates).
        initial_offset_m, initial_heading_deg: start pose error relative to the row.
        depth_attitude: project the mask with the base's roll and pitch relative to the
            ground plane fitted to the rendered depth image (:func:`attitude_from_depth`)
            instead of assuming the ground ahead is level with the base.
    """
    out = check_output(Path(out))
    if seed < 0:
        raise ConfigError(f"seed: expected >= 0, got {seed}")
    segmenter = segmenter or exg_otsu_segmenter
    control = control or ControlConfig()
    distance = distance_m or (QUICK_DISTANCE_M if quick else FULL_DISTANCE_M)
    if not distance > 0:
        raise ConfigError(f"distance_m: expected > 0, got {distance}")
    w, h = image_size or (QUICK_IMAGE if quick else (640, 480))
    config = AgrivisionConfig(camera=CameraConfig(width_px=w, height_px=h))
    preset = get_preset(PRESET)
    row_length = START_X_M + distance + END_MARGIN_M
    spec = preset.field.model_copy(update={"row_length_m": row_length, **(field_overrides or {})})
    spec = type(spec).model_validate(spec.model_dump())  # re-validate the overrides
    yield f"building field {spec.row_length_m:.0f} m x {spec.rows} rows"
    field = build_field(spec, seed=seed)
    layout, terrain = field.layout, field.terrain
    row = layout.rows // 2
    from agrivision.sim.episode import default_camera, default_mount

    camera, mount = default_camera(config), default_mount(config)
    renderer = Renderer(field.scene)
    rng = np.random.default_rng([seed, 5])
    guidance_cfg = guidance or GuidanceConfig(
        plane_height_m=EXG_PLANE_HEIGHT_M if segmenter is exg_otsu_segmenter else 0.0)
    estimators: dict[tuple[int, int], GuidanceEstimator] = {}
    controller = SteeringController(control)
    kalman = RowKalmanFilter(row_filter) if row_filter is not None and row_filter.enabled else None

    fps = config.camera.fps
    dt = 1.0 / fps
    frames = int(math.floor(distance / (control.speed_mps * dt))) + 1
    x0 = START_X_M
    h0 = float(layout.heading(x0))
    x = x0 - initial_offset_m * math.sin(h0)
    y = float(layout.centerline_y(row, x0)) + initial_offset_m * math.cos(h0)
    yaw = h0 + math.radians(initial_heading_deg)

    log = np.zeros((frames, 8))  # x, y, yaw, cross-track, heading error, psi_est, e_est, omega
    lost = 0
    for k in range(frames):
        if x > layout.length_m - 1.0:
            raise ConfigError(f"the robot left the row at x = {x:.2f} m (row length {layout.length_m} m)")
        z = float(terrain.height(x, y))
        roll, pitch = terrain_attitude(terrain, np.array([x, y]), yaw)
        base = SE3.from_rpy((x, y, z), float(roll), float(pitch), yaw)
        view = renderer.render(camera, base @ mount.base_from_optical, preset.lighting,
                               preset.sensor, rng)
        mask = np.ascontiguousarray(segmenter(view.rgb), dtype=np.uint8)
        if mask.ndim != 2:
            raise ConfigError(f"segmenter: expected a (h, w) mask, got shape {mask.shape}")
        key = (mask.shape[1], mask.shape[0])
        if key not in estimators:
            estimators[key] = GuidanceEstimator(camera.scaled(*key), mount, guidance_cfg)
        attitude = attitude_from_depth(view.depth, camera, mount, rng=k) if depth_attitude else None
        est = estimators[key].estimate(mask, *(attitude or (None, None)))
        lost += not est.ok
        omega = controller(kalman.update(est, dt) if kalman is not None else est)
        d, row_heading = cross_track(layout, row, x, y)
        log[k] = (x, y, yaw, d, float(wrap_angle(yaw - row_heading)), est.heading_deviation_rad,
                  est.lateral_offset_m, omega)
        if k % max(1, frames // 10) == 0:
            yield (f"frame {k}/{frames}: x {x:.2f} m, cross-track {100 * d:+.1f} cm, "
                   f"estimate {100 * est.lateral_offset_m:+.1f} cm, omega {omega:+.3f} rad/s")
        x, y, yaw = unicycle_step(x, y, yaw, control.speed_mps, omega, dt)

    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(log[:, 0]), np.diff(log[:, 1])))])
    metrics: dict[str, Any] = {
        **_errors(log[:, 3], log[:, 4]),
        "after_settling": {**_errors(log[travelled >= SETTLING_M, 3], log[travelled >= SETTLING_M, 4]),
                           "from_m": SETTLING_M},
        "estimate": {  # guidance estimates vs. truth, frames with an estimate only
            "lateral_mae_m": _nan_mae(log[:, 6], log[:, 3]),
            "heading_mae_deg": math.degrees(_nan_mae(log[:, 5], log[:, 4])),
        },
        "frames": frames,
        "no_estimate_frames": lost,
        "row_length_m": float(layout.length_m),
        "distance_m": float(travelled[-1]),
        "image_width_px": w,
        "image_height_px": h,
        "segmenter": getattr(segmenter, "__name__", type(segmenter).__name__),
        "speed_mps": control.speed_mps,
        "row_filter": kalman is not None,
        "plane_height_m": guidance_cfg.plane_height_m,
        "depth_attitude": depth_attitude,
    }
    write_results(out, metrics, config, experiment="closed_loop")
    (out / "control.yaml").write_text(
        "\n".join(f"{k}: {v}" for k, v in control.model_dump().items()) + "\n", encoding="utf-8")
    np.savetxt(out / "path.csv", log, delimiter=",", comments="",
               header="x_m,y_m,yaw_rad,cross_track_m,heading_error_rad,psi_est_rad,e_est_m,yaw_rate_rad_s")
    _plot(out / "closed_loop.png", layout, row, log, travelled)
    yield (f"cross-track RMS {100 * metrics['cross_track_rms_m']:.2f} cm, max "
           f"{100 * metrics['cross_track_max_m']:.2f} cm, heading RMS "
           f"{metrics['heading_rms_deg']:.2f} deg, {lost}/{frames} frames without estimate")


def _nan_mae(estimate: NDArray[np.float64], truth: NDArray[np.float64]) -> float:
    err = np.abs(estimate - truth)
    err = err[np.isfinite(err)]
    return float(err.mean()) if err.size else math.nan


def _errors(cross: NDArray[np.float64], heading: NDArray[np.float64]) -> dict[str, float]:
    if cross.size == 0:
        return {"cross_track_rms_m": math.nan, "cross_track_max_m": math.nan,
                "heading_rms_deg": math.nan}
    return {"cross_track_rms_m": float(np.sqrt(np.mean(cross**2))),
            "cross_track_max_m": float(np.max(np.abs(cross))),
            "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(heading**2))))}


def _plot(path: Path, layout: RowLayout, row: int, log: NDArray[np.float64],
          travelled: NDArray[np.float64]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, err) = plt.subplots(2, 1, figsize=(10, 6), constrained_layout=True)
    for i in range(layout.rows):
        line = layout.centerline(i, step_m=0.25)
        top.plot(line[:, 0], line[:, 1], color="green", lw=3 if i == row else 1,
                 alpha=0.5 if i == row else 0.3, label="row centre lines" if i == 0 else None)
    top.plot(log[:, 0], log[:, 1], color="crimson", lw=1, label="driven path (base origin)")
    lo, hi = log[:, 0].min() - 1, log[:, 0].max() + 1
    top.set_xlim(lo, hi)
    centre = layout.centerline_y(row, log[:, 0])
    top.set_ylim(centre.min() - 1.5 * layout.lane_spacing_m, centre.max() + 1.5 * layout.lane_spacing_m)
    top.set_xlabel("field x (m)")
    top.set_ylabel("field y (m)")
    top.set_title("closed-loop row following: top view")
    top.legend(loc="upper left", fontsize=8)
    err.plot(travelled, 100 * log[:, 3], color="crimson", label="true cross-track error")
    err.plot(travelled, 100 * log[:, 6], color="grey", lw=0.7, label="estimated lateral offset")
    err.axhline(0, color="k", lw=0.5)
    err.set_xlabel("distance driven (m)")
    err.set_ylabel("offset (cm, > 0 left)")
    err.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
