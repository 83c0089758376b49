"""Voxel map at scale (seed 2, issue 16): label-map integration throughput and the eq. 2
refinement of a 1-million-voxel map.

(a) Integration: ``--frames`` synthetic Kinect-v2-like depth frames (512 x 424 = 217k pixels,
fx = fy = 365 px) along a 20 m greenhouse corridor: the camera 1 m up, tilted 30 deg down and
turned 45 deg to the left / right row in turn; pixels see the plant rows (y = +-0.8 m, tree,
leaves up to 0.4 m in front of the row plane), the floor (pavement) or the roof (building) and
are kept within 0.5-4.5 m (the rest: no return, NaN). Timed in the same run, each over the
whole drive into a fresh map, the median of ``--repeats`` drives:

* ``incremental``: :class:`agrivision.mapping.voxels.LabelVoxelMap` (per frame: a bincount
  over the frame's voxel box, an Open3D hash lookup of its voxels, an add into the rows);
* ``incremental_soft``: the same with ``(N, 3)`` soft probabilities;
* ``unique_resort``: the former ``integrate`` (all keys of the map and the frame through
  ``np.unique(axis=0)`` and ``np.add.at`` every frame), the baseline;
* ``incremental_1m_map`` / ``unique_resort_1m_map``: the same drive into a map that already
  holds 1 million voxels elsewhere (filled untimed; the baseline over the first
  ``--big-baseline-frames`` frames only): the new map's cost does not grow with the map;
* ``o3d_vbg_tsdf``: Open3D's ``VoxelBlockGrid`` TSDF integration of the same depth images at
  0.2 m (no labels: a reference for a well-optimised C++ fusion, not the same task).

(b) Refinement: a 1-million-voxel map (a 100 m x 16 m x 5 m block, random labels) and the
voxels inside the robot cuboid along a 20 m drive (:func:`traversed_voxels`); median of
``--repeats`` of: ``LabelVoxelMap.refine`` (probabilities, hash lookup of the traversed keys,
Bayes update), ``probabilities`` alone, ``refine_by_traversal`` (given the probabilities:
bounding-box prefilter + sorted search) and the former ``refine_by_traversal``
(``search_all_keys``: every map key searched among the traversed keys).

Threads: run it both ways and say which, the machine's other load too:

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/voxel_map.py [--frames 30] [--repeats 3]
    .venv/bin/python benchmarks/voxel_map.py
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
from timing import cpu_name

from agrivision.config import SemanticMapConfig
from agrivision.geometry import SE3
from agrivision.mapping.traversal import bayes_traversal_update, refine_by_traversal, traversed_voxels
from agrivision.mapping.voxels import LabelVoxelMap, key_index, voxel_keys

WIDTH, HEIGHT, FOCAL_PX = 512, 424, 365.0
ROW_Y_M, ROOF_Z_M, CAMERA_Z_M = 0.8, 2.5, 1.0
MIN_RANGE_M, MAX_RANGE_M = 0.5, 4.5
CORRIDOR_M = 20.0


class UniqueResortMap:
    """The former ``LabelVoxelMap.integrate`` (before issue 16), kept as the baseline: every
    frame re-sorts the whole map with the frame's keys."""

    def __init__(self, voxel_size_m: float, n_classes: int) -> None:
        self.voxel_size_m = voxel_size_m
        self.keys = np.zeros((0, 3), np.int64)
        self.counts = np.zeros((0, n_classes))

    def integrate(self, points: np.ndarray, labels: np.ndarray) -> None:
        c = self.counts.shape[1]
        weights = np.zeros((len(points), c))
        weights[np.arange(len(points)), labels.astype(np.int64)] = 1.0
        valid = np.all(np.isfinite(points), axis=1)
        all_keys = np.concatenate([self.keys, voxel_keys(points[valid], self.voxel_size_m)])
        all_counts = np.concatenate([self.counts, weights[valid]])
        self.keys, inverse = np.unique(all_keys, axis=0, return_inverse=True)
        self.counts = np.zeros((len(self.keys), c))
        np.add.at(self.counts, inverse.reshape(-1), all_counts)

    def __len__(self) -> int:
        return len(self.keys)


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: Base (x forward, y left, z up) from optical (x right, y down, z forward).
BASE_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def synthetic_frames(n: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``n`` frames along the corridor: depth (H, W) float32 (0 = no return), world-from-optical
    4x4, world points (H*W, 3) (NaN without return), labels (H*W,) and soft probabilities."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    rays = np.stack([(u - WIDTH / 2) / FOCAL_PX, (v - HEIGHT / 2) / FOCAL_PX, np.ones_like(u)], -1)
    rays = rays.reshape(-1, 3)
    frames = []
    for k in range(n):
        yaw = np.radians(45.0 if k % 2 == 0 else -45.0)
        rot = _rot_z(yaw) @ _rot_y(np.radians(30.0)) @ BASE_FROM_OPTICAL
        origin = np.array([CORRIDOR_M * k / max(1, n - 1), 0.0, CAMERA_Z_M])
        w = rays @ rot.T  # world direction per unit optical depth
        with np.errstate(divide="ignore", invalid="ignore"):
            hits = np.stack([(ROW_Y_M - origin[1]) / w[:, 1], (-ROW_Y_M - origin[1]) / w[:, 1],
                             (0.0 - origin[2]) / w[:, 2], (ROOF_Z_M - origin[2]) / w[:, 2]], 1)
        hits[~(hits > 0)] = np.inf
        surface = hits.argmin(axis=1)
        depth = hits[np.arange(len(hits)), surface]
        plant = surface < 2
        depth[plant] -= rng.uniform(0.0, 0.4, int(plant.sum()))  # leaves in front of the row plane
        seen = (depth >= MIN_RANGE_M) & (depth <= MAX_RANGE_M)
        truth = np.where(plant, 1, np.where(surface == 2, 2, 0))
        labels = np.where(rng.random(len(truth)) < 0.2, rng.integers(0, 3, len(truth)), truth)
        probs = rng.dirichlet(np.ones(3), len(truth)) * 0.5
        probs[np.arange(len(truth)), labels] += 0.5
        points = origin + w * np.where(seen, depth, np.nan)[:, None]
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rot, origin
        frames.append({"depth": np.where(seen, depth, 0.0).reshape(HEIGHT, WIDTH).astype(np.float32),
                       "world_from_optical": pose, "points": points, "labels": labels, "probs": probs})
    return frames


def _median_s(run: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _big_grid(offset_x: int) -> np.ndarray:
    """``(1e6, 3)`` keys of a 100 m x 16 m x 5 m block of 0.2 m voxels, ``offset_x`` voxels along x."""
    axes = np.meshgrid(np.arange(offset_x, offset_x + 500), np.arange(-40, 40), np.arange(25), indexing="ij")
    return np.stack(axes, -1).reshape(-1, 3)


def _prefilled(classes: tuple[str, ...], grid: np.ndarray, rng: np.random.Generator) -> LabelVoxelMap:
    m = LabelVoxelMap(0.2, classes)
    for chunk in np.array_split(np.arange(len(grid)), 10):  # 10 "frames" of 100k new voxels
        m.integrate((grid[chunk] + 0.5) * 0.2, labels=rng.integers(0, len(classes), len(chunk)))
    return m


def integration(frames: list[dict[str, np.ndarray]], repeats: int, baseline_repeats: int,
                with_o3d: bool, big_baseline_frames: int) -> dict[str, dict[str, float]]:
    classes = SemanticMapConfig().classes
    valid = [int(np.isfinite(f["points"][:, 0]).sum()) for f in frames]
    voxels: dict[str, int] = {}
    rng = np.random.default_rng(2)
    far = _big_grid(1000)  # 200 m past the corridor: the drive adds its own voxels beside 1M others

    def timed(m: LabelVoxelMap | UniqueResortMap, used: list[dict[str, np.ndarray]],
              soft: bool = False) -> float:
        t0 = time.perf_counter()
        for f in used:
            if isinstance(m, UniqueResortMap):
                m.integrate(f["points"], f["labels"])
            elif soft:
                m.integrate(f["points"], probabilities=f["probs"])
            else:
                m.integrate(f["points"], labels=f["labels"])
        seconds = time.perf_counter() - t0
        voxels[type(m).__name__] = len(m)
        return seconds

    def resort_prefilled() -> UniqueResortMap:
        m = UniqueResortMap(0.2, len(classes))
        m.keys = far.astype(np.int64)  # already sorted lexicographically, as np.unique leaves them
        m.counts = np.eye(len(classes))[rng.integers(0, len(classes), len(far))]
        return m

    n_big = max(1, min(big_baseline_frames, len(frames)))
    k = len(frames)
    # name: (one timed drive, how many drives, frames per drive)
    runs: dict[str, tuple[Callable[[], float], int, int]] = {
        "incremental": (lambda: timed(LabelVoxelMap(0.2, classes), frames), repeats, k),
        "incremental_soft": (lambda: timed(LabelVoxelMap(0.2, classes), frames, soft=True), repeats, k),
        "unique_resort": (lambda: timed(UniqueResortMap(0.2, len(classes)), frames), baseline_repeats, k),
        "incremental_1m_map": (lambda: timed(_prefilled(classes, far, rng), frames), baseline_repeats, k),
        "unique_resort_1m_map": (lambda: timed(resort_prefilled(), frames[:n_big]), 1, n_big),
    }
    if with_o3d:
        runs["o3d_vbg_tsdf"] = (lambda: _o3d_tsdf(frames, voxels), repeats, k)
    timed(LabelVoxelMap(0.2, classes), frames)  # warm-up: Open3D's import, first allocations
    drive_voxels = voxels["LabelVoxelMap"]
    out: dict[str, dict[str, float]] = {}
    for name, (run, n, used) in runs.items():
        seconds = statistics.median(run() for _ in range(n))
        points, with_depth = WIDTH * HEIGHT * used, sum(valid[:used])
        out[name] = {"total_s": round(seconds, 3), "ms_per_frame": round(1000 * seconds / used, 2),
                     "mpoints_per_s": round(points / seconds / 1e6, 2),
                     "mvalid_points_per_s": round(with_depth / seconds / 1e6, 2), "frames": used}
        if name == "unique_resort":  # same points, same voxels: the baseline and the new map agree
            assert voxels["UniqueResortMap"] == drive_voxels, voxels
            out["incremental"]["voxels"] = out[name]["voxels"] = drive_voxels
    if "o3d_vbg_tsdf" in out:
        out["o3d_vbg_tsdf"]["blocks"] = voxels["o3d_vbg_tsdf"]
    out["frames"] = {"count": len(frames), "points_per_frame": WIDTH * HEIGHT,
                     "valid_per_frame": round(sum(valid) / len(frames))}
    return out


def _o3d_tsdf(frames: list[dict[str, np.ndarray]], voxels: dict[str, int]) -> float:
    """Seconds of Open3D's TSDF integration of the drive (the grid's creation not timed)."""
    import open3d as o3d

    o3c = o3d.core
    device = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
                                        attr_channels=((1), (1)), voxel_size=0.2, block_resolution=8,
                                        block_count=1000, device=device)
    intrinsic = o3c.Tensor([[FOCAL_PX, 0, WIDTH / 2], [0, FOCAL_PX, HEIGHT / 2], [0, 0, 1]], o3c.float64)
    t0 = time.perf_counter()
    for f in frames:
        depth = o3d.t.geometry.Image(o3c.Tensor(f["depth"]))
        extrinsic = o3c.Tensor(np.linalg.inv(f["world_from_optical"]), o3c.float64)
        blocks = vbg.compute_unique_block_coordinates(depth, intrinsic, extrinsic, 1.0, MAX_RANGE_M)
        vbg.integrate(blocks, depth, intrinsic, extrinsic, 1.0, MAX_RANGE_M)
    seconds = time.perf_counter() - t0
    voxels["o3d_vbg_tsdf"] = int(vbg.hashmap().size())
    return seconds


def search_all_keys(keys: np.ndarray, probabilities: np.ndarray, traversed: np.ndarray,
                    likelihood: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The former ``refine_by_traversal``: every map key searched among the traversed keys."""
    probs = np.array(probabilities, dtype=np.float64, copy=True)
    hit = key_index(traversed, keys) >= 0
    probs[hit] = bayes_traversal_update(probs[hit], likelihood)
    return probs, hit


def refinement(repeats: int) -> dict[str, float]:
    cfg = SemanticMapConfig()
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    m = _prefilled(cfg.classes, _big_grid(0), rng)
    build_s = time.perf_counter() - t0
    poses = [SE3.from_rpy((float(x), 0.0, 0.0)) for x in np.arange(40.0, 40.0 + CORRIDOR_M, 0.1)]
    t0 = time.perf_counter()
    traversed = traversed_voxels(poses, cfg.robot_size_m, cfg.voxel_size_m)
    traversed_s = time.perf_counter() - t0
    lik = cfg.traversable_likelihood
    probs = m.probabilities()
    ms = {
        "refine_method": _median_s(lambda: m.refine(traversed, lik), repeats),
        "probabilities_only": _median_s(m.probabilities, repeats),
        "refine_by_traversal_bbox": _median_s(lambda: refine_by_traversal(m.keys, probs, traversed, lik),
                                              repeats),
        "search_all_keys": _median_s(lambda: search_all_keys(m.keys, probs, traversed, lik), repeats),
    }
    new, hit = m.refine(traversed, lik)
    old, old_hit = search_all_keys(m.keys, probs, traversed, lik)
    assert np.array_equal(hit, old_hit) and np.allclose(new, old)
    out = {f"{k}_ms": round(1000 * v, 1) for k, v in ms.items()}
    out.update({"map_voxels": len(m), "traversed_voxels": len(traversed), "traversed_in_map": int(hit.sum()),
                "build_1m_voxels_s": round(build_s, 2), "traversed_voxels_s": round(traversed_s, 2)})
    return out


def _table(integ: dict[str, dict[str, float]], refine: dict[str, float]) -> str:
    count, voxels = integ["frames"]["count"], integ["incremental"]["voxels"]
    lines = [f"integration (median of the drives; {count} frames, a map of {voxels} voxels)",
             f"{'method':<22} {'total s':>8} {'ms/frame':>9} {'Mpts/s':>8} {'Mvalid/s':>9}"]
    for name, row in integ.items():
        if name != "frames":
            lines.append(f"{name:<22} {row['total_s']:>8.3f} {row['ms_per_frame']:>9.2f} "
                         f"{row['mpoints_per_s']:>8.2f} {row['mvalid_points_per_s']:>9.2f}")
    lines += ["", f"refinement of {refine['map_voxels']} voxels ({refine['traversed_voxels']} traversed)",
              *(f"{k[:-3]:<26} {v:>8.1f} ms" for k, v in refine.items() if k.endswith("_ms"))]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="depth frames along the corridor")
    parser.add_argument("--repeats", type=int, default=5, help="timed drives / refinements (median)")
    parser.add_argument("--baseline-repeats", type=int, default=3, help="timed drives of unique_resort")
    parser.add_argument("--big-baseline-frames", type=int, default=2,
                        help="frames of unique_resort into the 1M-voxel map (~1 s each)")
    parser.add_argument("--no-o3d", action="store_true", help="skip Open3D's VoxelBlockGrid TSDF reference")
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    frames = synthetic_frames(args.frames)
    result = {"cpu": cpu_name(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS", "default"),
              "integration": integration(frames, args.repeats, args.baseline_repeats, not args.no_o3d,
                                         args.big_baseline_frames),
              "refinement": refinement(args.repeats)}
    print(f"{result['cpu']}, OMP_NUM_THREADS={result['omp_num_threads']}, {args.frames} frames of "
          f"{WIDTH * HEIGHT} points ({result['integration']['frames']['valid_per_frame']} with depth)")
    print(_table(result["integration"], result["refinement"]))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)


if __name__ == "__main__":
    main()
