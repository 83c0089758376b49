"""`agrivision rows detect` end to end: a simulated carrot drive written as a rosbag by
`agrivision sim field`, crop lines by every method and input, scored against the exact truth
with Table 1's tolerances (|d theta| < 2 deg, |d r| < 5 cm, |d d| < 10 %)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.evaluation.detection import line_hits
from agrivision.io.episode import read_truth_poses
from agrivision.sim.presets import get_preset

runner = CliRunner()
#: Long enough for the particle filter to converge (it needs about 8 frames on carrot rows).
FRAMES = 24
#: The crop-line camera of the Table 1 experiment (0.8 m high, 45 deg down, 60 deg vertical FOV)
#: at 320x240.
CONFIG = {"camera": {"width_px": 320, "height_px": 240, "vertical_fov_deg": 60.0},
          "mount": {"height_m": 0.8, "tilt_down_deg": 45.0, "lateral_m": 0.0, "forward_m": 0.0}}


@pytest.fixture(scope="module")
def carrot(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("carrot")
    config = root / "seed4.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    episode = root / "episode"
    result = runner.invoke(app, ["sim", "field", "--preset", "carrot", "--frames", str(FRAMES), "--seed", "3",
                                 "-c", str(config), "-o", str(episode)])
    assert result.exit_code == 0, result.output
    return episode, config


def _rates(episode: Path, rows_csv: Path) -> tuple[dict[str, float], int]:
    """Detection rates (%) of rows.csv over all frames of the drive (a missing frame misses)."""
    truth = read_truth_poses(episode)
    d_true = get_preset("carrot").field.lane_spacing_m
    with rows_csv.open() as fh:
        rows = {int(r["frame"]): r for r in csv.DictReader(fh)}
    hits = []
    for k in range(FRAMES):
        r = rows.get(k)
        if r is None or r["found"] != "1":
            hits.append({"r": False, "theta": False, "d": False, "all": False})
            continue
        hits.append(line_hits(float(r["r_m"]), float(r["theta_rad"]), float(r["d_m"]),
                              -float(truth.lateral_offset_m[k]),
                              math.pi / 2 - float(truth.heading_deviation_rad[k]), d_true))
    rates = {key: 100.0 * float(np.mean([h[key] for h in hits])) for key in ("r", "theta", "d", "all")}
    return rates, len(rows)


@pytest.mark.parametrize(("method", "vegetation"), [
    ("ransac", "nird"), ("pf", "nird"), ("ransac", "nir"), ("pf", "ndvi"), ("ransac", "ndvi"), ("pf", "exg"),
    ("ransac", "exg"),
])
def test_rows_detect_finds_the_rows(carrot: tuple[Path, Path], tmp_path: Path, method: str,
                                    vegetation: str) -> None:
    episode, config = carrot
    out = tmp_path / "lines"
    result = runner.invoke(app, ["rows", "detect", str(episode), "--method", method, "--input", vegetation,
                                 "-c", str(config), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rates, n = _rates(episode, out / "rows.csv")
    assert n == FRAMES  # every frame of the drive processed, none skipped
    # Measured on this drive (seed 3, 24 frames): NIRD finds all three parameters in 92 % (RANSAC)
    # / 71 % (PF, which converges over the first ~8 frames) of the frames. Without height the
    # weeds and dead plants between the rows stay "vegetation": the followed row's orientation is
    # still found in most frames, its offset in most (NDVI, ExG) or about half (NIR alone: 54 %),
    # the spacing rarely (Table 1's point for NIRD).
    assert rates["theta"] >= 70.0, rates
    assert rates["r"] >= (50.0 if vegetation == "nir" else 70.0), rates
    if vegetation == "nird":
        assert rates["all"] >= 65.0, rates
    assert (out / "config.yaml").is_file() and (out / "overlays" / "000000.png").is_file()
