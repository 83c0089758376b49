"""The StalkNet runner on a small simulated field, with the truth's boxes and masks standing in for
the networks: the geometric back end, merge and count measured against the exact truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agrivision.experiments.stalknet import TruthBoxRunner, TruthMasker, _config, score
from agrivision.sim.stalkfield import StalkFieldSpec, read_stalk_truth, simulate_stalk_field

#: Two ranges at the quick size (320x240, 500 px focal: 1.6 mm per pixel at the row).
SPEC = StalkFieldSpec(ranges=2, width_px=320, height_px=240, focal_px=500.0, stalks_per_range=(20, 30))


@pytest.fixture(scope="module")
def field(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("stalks") / "field"
    simulate_stalk_field(SPEC, out, seed=3)
    return out


def test_exact_boxes_and_masks_count_and_measure_the_ranges(field: Path):
    truth = read_stalk_truth(field)
    runner = TruthBoxRunner(_config(quick=True), truth, TruthMasker(field))
    frames = list(runner.run(runner.source(field)))
    merged, ranges = runner.summarise(frames)
    scores = score(frames, merged, truth, SPEC.alley_m, runner.camera_x_m)
    # Seen views are merged: each range's count within 3 of the truth (of 20..30 stalks) and the
    # ranges found where they are.
    counts = scores["count"]
    assert counts["ranges"] == 2 and counts["mae"] <= 3.0, counts
    assert len(ranges) == 2
    for found, (x0, x1) in zip(ranges, truth.ranges.x_m, strict=True):
        assert x0 - 0.2 <= found.x_start_m and found.x_end_m <= x1 + 0.2
    # Widths at 12 in against the calliper axis: within 2 mm on average at 1.6 mm per pixel.
    assert scores["width"]["n"] >= 0.5 * truth.ranges.stalks.sum()
    assert scores["width"]["mae_mm"] <= 2.0, scores["width"]
    assert scores["detection"]["ap50"] == pytest.approx(1.0)  # the truth's own boxes
    assert len(runner.skipped) <= 2
    assert all(np.isfinite(s.position).all() for s in merged)
