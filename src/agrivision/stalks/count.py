"""Stalks seen in several frames merged into one, and counted per range.

The camera takes a pair every few centimetres of travel, so each stalk is in several frames.
Baweja et al. 2017 count per image and normalise by the field of view (their Sec. 4.2, "due to
inability to get accurate homography"); merging the views by position is their future work.
Here each view's point at the measuring height is placed in the odometry frame, and views are
linked frame by frame to the nearest track within ``merge_radius_m`` along the row and
``merge_across_m`` across it (an optimal assignment per frame: two stalks of one frame are never
merged; two boxes of one frame placed within the ellipse are one stalk seen twice). A merged
stalk's width is the median of its measured views. Ranges are runs of stalks along the row
separated by gaps longer than ``alley_gap_m`` (Sec. 4.1: 7 ft ranges, 5 ft alleys).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from agrivision.stalks.measure import FrameStalks, StalkView

FloatArray = NDArray[np.float64]

#: Views of a stalk without a position (no depth) cannot be merged and are not counted.
_UNPLACED = ("no depth", "12 in not in view")
#: Cost of an impossible assignment (beyond the merge radius).
_FAR = 1e9


@dataclass
class MergedStalk:
    """One stalk from all the frames that saw it.

    Attributes:
        stalk_id: 1-based, in order along the row.
        position: ``(3,)`` mean position of its views (odometry frame, m).
        views: the views merged.
        range_index: 0-based range along the row (set by :func:`split_ranges`).
    """

    stalk_id: int
    position: FloatArray
    views: list[StalkView] = field(default_factory=list)
    range_index: int = -1

    @property
    def widths_m(self) -> FloatArray:
        """Widths of the measured views (m)."""
        return np.array([v.width_m for v in self.views if v.status == "measured"], dtype=np.float64)

    @property
    def width_m(self) -> float:
        """Median width of the measured views (NaN when none was measured)."""
        w = self.widths_m
        return float(np.median(w)) if w.size else float("nan")

    @property
    def confidence(self) -> float:
        """Mean detector score of its views."""
        return float(np.mean([v.score for v in self.views]))


@dataclass(frozen=True)
class RangeCount:
    """One range: its stalks and the paper's count per metre from the images.

    Attributes:
        range_index: 0-based along the row.
        x_start_m, x_end_m: extent of its stalks along the row (odometry x, m).
        count: merged stalks.
        count_per_m: ``count`` over the extent plus one mean spacing (a range of ``n`` evenly
            spaced stalks spans ``n - 1`` spacings).
        image_count_per_m: the paper's measure: detections per frame over each frame's field of
            view at the canopy distance, averaged over the frames whose centre lies in the range.
        mean_width_m: mean of its stalks' widths (NaN when none was measured).
    """

    range_index: int
    x_start_m: float
    x_end_m: float
    count: int
    count_per_m: float
    image_count_per_m: float
    mean_width_m: float


def row_line_offset(frames: Sequence[FrameStalks]) -> float:
    """The row's line in the odometry frame as ``y = offset`` (m): the median across-row position
    of the placed views (the robot drives along the row, odometry x)."""
    ys = [v.position[1] for f in frames for v in f.views
          if v.status not in _UNPLACED and np.all(np.isfinite(v.position))]
    return float(np.median(ys)) if ys else float("nan")


def merge_views(frames: Sequence[FrameStalks], radius_m: float, across_m: float | None = None,
                row_half_width_m: float | None = None) -> list[MergedStalk]:
    """Link the placed views of consecutive frames into stalks (module docstring).

    Args:
        frames: frames in recording order.
        radius_m: largest distance (m) along the row (odometry x: the robot drives along it)
            between a view and the running mean of the track it joins.
        across_m: the same across the row (odometry y), where a stereo depth is less precise than
            an image column; None: ``radius_m``. The two make an ellipse.
        row_half_width_m: views placed farther than this from the row's line
            (:func:`row_line_offset`) are left out: their depth came from a leaf in front of the
            stalk, not from the stalk (None: all are kept).

    Returns:
        Merged stalks sorted along x, ids 1..N in that order.
    """
    across_m = radius_m if across_m is None else across_m
    if not (radius_m > 0 and across_m > 0):
        raise ValueError(f"radius_m / across_m: expected > 0, got {radius_m}, {across_m}")
    scale = np.array([1.0, radius_m / across_m])  # the ellipse as a circle of radius_m
    line = row_line_offset(frames) if row_half_width_m is not None else float("nan")
    tracks: list[MergedStalk] = []
    for frame in frames:
        placed = [v for v in frame.views if v.status not in _UNPLACED and np.all(np.isfinite(v.position))
                  and not abs(v.position[1] - line) > (row_half_width_m or np.inf)]
        placed = _one_per_place(placed, scale, radius_m)
        if not placed:
            continue
        points = np.array([v.position[:2] for v in placed]) * scale
        if tracks:
            centres = np.array([t.position[:2] for t in tracks]) * scale
            cost = np.linalg.norm(points[:, None, :] - centres[None, :, :], axis=2)
            cost = np.where(cost <= radius_m, cost, _FAR)
            rows, cols = linear_sum_assignment(cost)
            pairs = {int(r): int(c) for r, c in zip(rows, cols, strict=True) if cost[r, c] < _FAR}
        else:
            pairs = {}
        for k, view in enumerate(placed):
            if k in pairs:
                track = tracks[pairs[k]]
                track.views.append(view)
                track.position = np.mean([v.position for v in track.views], axis=0)
            else:
                tracks.append(MergedStalk(stalk_id=0, position=np.asarray(view.position, float).copy(),
                                          views=[view]))
    tracks.sort(key=lambda t: float(t.position[0]))
    for k, track in enumerate(tracks, start=1):
        track.stalk_id = k
    return tracks


def _one_per_place(views: list[StalkView], scale: FloatArray, radius_m: float) -> list[StalkView]:
    """One view per stalk of a frame: two boxes whose stalks lie within the merge ellipse of each
    other (a box around a hidden stalk whose snip shows the stalk in front) keep the better
    scored."""
    kept: list[StalkView] = []
    for view in sorted(views, key=lambda v: -v.score):
        if all(np.linalg.norm((view.position[:2] - k.position[:2]) * scale) > radius_m for k in kept):
            kept.append(view)
    return kept


def split_ranges(stalks: Sequence[MergedStalk], alley_gap_m: float,
                 frames: Sequence[FrameStalks] = (), frame_x_m: Sequence[float] = ()) -> list[RangeCount]:
    """Group stalks (sorted along x) into ranges at gaps longer than ``alley_gap_m``; sets each
    stalk's ``range_index``. ``frames`` with their camera x positions ``frame_x_m`` give the
    paper's per-image count per metre (NaN without them)."""
    if not alley_gap_m > 0:
        raise ValueError(f"alley_gap_m: expected > 0, got {alley_gap_m}")
    if not stalks:
        return []
    x = np.array([float(s.position[0]) for s in stalks])
    if np.any(np.diff(x) < 0):
        raise ValueError("split_ranges: stalks must be sorted along x (merge_views sorts them)")
    starts = np.concatenate([[0], np.flatnonzero(np.diff(x) > alley_gap_m) + 1, [len(x)]])
    ranges = []
    for r, (a, b) in enumerate(zip(starts[:-1], starts[1:], strict=True)):
        members = stalks[a:b]
        for s in members:
            s.range_index = r
        x0, x1 = float(x[a]), float(x[b - 1])
        n = b - a
        spacing = (x1 - x0) / (n - 1) if n > 1 else float("nan")
        extent = x1 - x0 + spacing if n > 1 else float("nan")
        per_image = [len([v for v in f.views]) / f.field_of_view_m
                     for f, fx in zip(frames, frame_x_m, strict=True)
                     if x0 <= fx <= x1 and np.isfinite(f.field_of_view_m) and f.field_of_view_m > 0]
        widths = [s.width_m for s in members if np.isfinite(s.width_m)]
        ranges.append(RangeCount(range_index=r, x_start_m=x0, x_end_m=x1, count=n,
                                 count_per_m=n / extent if n > 1 else float("nan"),
                                 image_count_per_m=float(np.mean(per_image)) if per_image else float("nan"),
                                 mean_width_m=float(np.mean(widths)) if widths else float("nan")))
    return ranges


__all__ = ["MergedStalk", "RangeCount", "row_line_offset", "merge_views", "split_ranges"]
