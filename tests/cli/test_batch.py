"""`agrivision batch` on a real Dask LocalCluster: a fleet of tiny simulated drives (and one
truncated bag) through `rows detect`, each input's folder the same as the single command's, the
bad input listed with the single command's error line, a rerun that redoes nothing; bad batch
parameters as one line; output names derived from the inputs and unique."""

from __future__ import annotations

import csv
import json
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from agrivision.batch import SUMMARY_COLUMNS, output_names, parse_seeds
from agrivision.cli import app
from agrivision.errors import ConfigError
from agrivision.io.runs import MANIFEST_NAME

runner = CliRunner()
#: The smallest drive that `rows detect` finds rows in: 80x60 NIR + depth, 4 frames of carrot rows.
CONFIG = {"camera": {"width_px": 80, "height_px": 60, "vertical_fov_deg": 60.0},
          "mount": {"height_m": 0.8, "tilt_down_deg": 45.0, "lateral_m": 0.0, "forward_m": 0.0}}
FRAMES = 4
ROBOTS = ("robot0", "robot1", "robot2")
#: RANSAC per frame: the cheapest method (the batch machinery, not the filter, is under test).
DETECT = ("--method", "ransac")


@pytest.fixture(autouse=True)
def _environment_kept() -> Iterator[None]:
    """Dask's nanny sets its worker variables (OMP_NUM_THREADS=1, PYTHONHASHSEED, ...) in its own
    process's environment before spawning a worker: put the test process's back for later tests."""
    saved = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(saved)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], Path, Path]:
    """``(good bags, truncated bag, config)``: three simulated drives, one bag folder each
    (``fleet/robotN/bag``: the same name in every recording), and a copy of the first one
    whose .mcap is cut in half."""
    root = tmp_path_factory.mktemp("fleet")
    config = root / "crop_lines.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    bags = []
    for seed, robot in enumerate(ROBOTS):
        episode = root / robot
        result = runner.invoke(app, ["sim", "field", "--preset", "carrot", "--frames", str(FRAMES), "--seed",
                                     str(seed), "-c", str(config), "-o", str(episode), "--quiet"])
        assert result.exit_code == 0, result.output
        bags.append(episode / "bag")
    broken = root / "broken" / "bag"
    shutil.copytree(bags[0], broken)
    (mcap,) = broken.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    return bags, broken, config


def _summary(out: Path) -> list[dict[str, str]]:
    with (out / "summary.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and tuple(rows[0]) == SUMMARY_COLUMNS
    return rows


def _files(folder: Path) -> dict[str, bytes]:
    """Every file of a run folder but the manifest (whose times differ), by relative path."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != MANIFEST_NAME}


def _mtimes(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


def test_batch_on_a_local_cluster_matches_the_single_command_and_reruns_nothing(
        fleet: tuple[list[Path], Path, Path], tmp_path: Path) -> None:
    import distributed

    bags, broken, config = fleet
    single = {}
    for bag in bags:
        out = tmp_path / "single" / bag.parent.name
        result = runner.invoke(app, ["rows", "detect", str(bag), *DETECT, "-c", str(config), "-o", str(out)])
        assert result.exit_code == 0, result.output
        single[bag.parent.name] = out
    alone = runner.invoke(app, ["rows", "detect", str(broken), *DETECT, "-c", str(config), "-o",
                                str(tmp_path / "single" / "broken")])
    assert alone.exit_code == 2
    broken_line = _one_error_line(alone.stderr)
    assert broken_line.startswith("agrivision: error: ") and str(broken) in broken_line

    out = tmp_path / "batch"
    inputs = [str(b) for b in [*bags, broken]]
    result = runner.invoke(app, ["batch", "rows", "detect", *inputs, "-o", str(out), "--workers", "2",
                                 *DETECT, "-c", str(config)])
    assert result.exit_code == 2, result.output
    rows = _summary(out)
    # Every recording's folder is called bag: the output names take the robot's folder too.
    assert [(r["input"], r["output"], r["status"]) for r in rows] == [
        (inputs[0], "robot0-bag", "done"), (inputs[1], "robot1-bag", "done"), (inputs[2], "robot2-bag", "done"),
        (inputs[3], "broken-bag", "failed")]
    assert all(float(r["seconds"]) > 0 and r["error"] == "" for r in rows[:3])
    assert rows[3]["error"] == broken_line  # the very line the command alone prints
    assert f"failed {inputs[3]}: {broken_line}" in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"agrivision: error: batch rows detect: 1 of 4 inputs failed (listed in {out / 'summary.csv'})")
    assert "3 done, 0 skipped, 1 failed of 4 inputs" in result.stdout
    assert not (out / "broken-bag").exists()  # a bag that cannot be opened leaves no folder
    for robot in ROBOTS:
        batched, alone_out = out / f"{robot}-bag", single[robot]
        files = _files(batched)
        assert {"rows.csv", "metrics.json", "config.yaml"} <= set(files)
        assert len([f for f in files if f.startswith("overlays/")]) == FRAMES
        assert files == _files(alone_out)  # rows.csv, metrics, config and overlays byte for byte
        manifest = json.loads((batched / MANIFEST_NAME).read_text())
        assert manifest["complete"] is True
        assert manifest["files"] == json.loads((alone_out / MANIFEST_NAME).read_text())["files"]

    # The rerun, on an existing cluster this time (the same Client code path): the complete
    # outputs are skipped and not touched; the failed input is tried again and fails again.
    before = {robot: _mtimes(out / f"{robot}-bag") for robot in ROBOTS}
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        again = runner.invoke(app, ["batch", "rows", "detect", *inputs, "-o", str(out), "--quiet",
                                    "--scheduler", cluster.scheduler_address, *DETECT, "-c", str(config)])
    assert again.exit_code == 2, again.output
    assert again.stdout == ""  # --quiet
    rows = _summary(out)
    assert [r["status"] for r in rows] == ["skipped", "skipped", "skipped", "failed"]
    assert [float(r["seconds"]) for r in rows[:3]] == [0.0, 0.0, 0.0]
    assert rows[3]["error"] == broken_line
    assert {robot: _mtimes(out / f"{robot}-bag") for robot in ROBOTS} == before

    # Without the broken bag there is nothing left to do: no cluster is started, exit code 0.
    done = runner.invoke(app, ["batch", "rows", "detect", *inputs[:3], "-o", str(out), *DETECT, "-c",
                               str(config)])
    assert done.exit_code == 0, done.output
    assert [r["status"] for r in _summary(out)] == ["skipped"] * 3
    assert "0 done, 3 skipped, 0 failed of 3 inputs" in done.stdout
    assert {robot: _mtimes(out / f"{robot}-bag") for robot in ROBOTS} == before


# --------------------------------------------------------------------------- bad parameters

@pytest.mark.parametrize(("args", "fragment"), [
    (["rows", "detect", "-o", "OUT"], "INPUT: no inputs given after `rows detect`"),
    (["rows", "detect", "a.bag", "-o", "OUT", "--workers", "0"], "--workers: expected at least 1 worker, got 0"
     ),
    (["rows", "detect", "a.bag", "-o", "OUT", "--workers", "two"], "batch: Invalid value for '--workers'"),
    (["train", "a.bag", "-o", "OUT"], "COMMAND: 'train' is not a per-input command"),
    (["rows", "follow", "a.bag", "-o", "OUT"], "COMMAND: 'rows follow' is not a per-input command"),
    ([], "--out: missing"),
    (["rows", "detect", "a.bag"], "--out: missing"),
    (["rows", "detect", "a.bag", "-o", "OUT", "--methd", "pf"],
     "--methd: not an option of `agrivision rows detect`"),
    (["rows", "detect", "a.bag", "-o", "OUT", "--method"], "--method: expected a value"),
    (["rows", "detect", "a.bag", "-o", "OUT", "--out-bag", "r.mcap"], "--out-bag: not for `agrivision batch"),
    (["rows", "detect", "a.bag", "a.bag", "-o", "OUT"], "INPUT a.bag: given twice"),
    (["rows", "detect", "a.bag", "-o", "OUT", "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"],
     "--workers: applies to the local cluster only"),
    (["segment", "-o", "OUT"], "segment: expected its CHECKPOINT before the inputs"),
    (["stalks", "measure", "a", "-o", "OUT"], "stalks measure: Missing option '--detector'"),
    (["sim", "field", "0-x", "-o", "OUT"], "SEED '0-x': expected a seed >= 0 or a range FIRST-LAST"),
    (["sim", "field", "3-1", "-o", "OUT"], "SEED '3-1': the range runs backwards"),
    (["sim", "field", "1", "--seed", "2", "-o", "OUT"], "--seed: not for `agrivision batch sim field`"),
    (["sim", "field", "1", "--frames", "many", "-o", "OUT"], "sim field: Invalid value for '--frames'"),
])
def test_bad_batch_parameters_are_one_line(tmp_path: Path, args: list[str], fragment: str) -> None:
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    result = runner.invoke(app, ["batch", *args])
    assert result.exit_code == 2, result.output
    line = _one_error_line(result.stderr)
    assert line.startswith("agrivision: error: ") and fragment in line, line
    assert "Traceback" not in result.output
    assert not (tmp_path / "out").exists()  # refused before anything is written


def test_an_unreachable_scheduler_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import agrivision.batch

    monkeypatch.setattr(agrivision.batch, "CONNECT_TIMEOUT_S", 1.0)  # Dask's own default waits 30 s
    result = runner.invoke(app, ["batch", "rows", "detect", str(tmp_path / "a.bag"), "-o",
                                 str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"])
    assert result.exit_code == 2, result.output
    assert "--scheduler tcp://127.0.0.1:9: cannot connect to a Dask scheduler" in _one_error_line(result.stderr)


def test_without_dask_the_error_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # what `import distributed` meets uninstalled
    result = runner.invoke(app, ["batch", "rows", "detect", str(tmp_path / "a.bag"), "-o",
                                 str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert "pip install agrivision[cluster]" in _one_error_line(result.stderr)


# --------------------------------------------------------------------------- names and seeds

def test_output_names_are_the_stems_made_unique(tmp_path: Path) -> None:
    (tmp_path / "a.bag").write_bytes(b"")
    (tmp_path / "a").mkdir()
    (tmp_path / "b.v2").mkdir()
    assert output_names([tmp_path / "a.bag", tmp_path / "b.v2", tmp_path / "c.mcap"]) == ["a", "b.v2", "c"]
    # Only the clashing names grow, by as many parent folders as they need.
    assert output_names([tmp_path / "north/day1/bag", tmp_path / "south/day1/bag", tmp_path / "x/drive"]) == [
        "north-day1-bag", "south-day1-bag", "drive"]
    # The same name in the same folder (a file beside a folder) is numbered in input order.
    assert output_names([tmp_path / "a.bag", tmp_path / "a"]) == ["a", "a-2"]
    assert output_names(["a", "a", "a-2"]) == ["a", "a-3", "a-2"]


def test_seeds_and_ranges() -> None:
    assert parse_seeds(["3", "0-2", "10-10"]) == [3, 0, 1, 2, 10]
    with pytest.raises(ConfigError, match="seed 2 is given twice"):
        parse_seeds(["0-3", "2"])
    with pytest.raises(ConfigError, match="SEED '-1'"):
        parse_seeds(["-1"])
