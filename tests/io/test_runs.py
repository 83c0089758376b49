"""Tests for the run-folder writer: validation, manifest-guarded overwrite, tables, crash safety."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydantic import BaseModel

import agrivision
from agrivision.errors import ConfigError
from agrivision.io.atomic import atomic_path
from agrivision.io.masks import read_image, read_mask_png
from agrivision.io.runs import MANIFEST_NAME, RunWriter, is_complete_run


def _manifest(out: Path) -> dict:
    return json.loads((out / MANIFEST_NAME).read_text(encoding="utf-8"))


def _csv_rows(path: Path) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


def _rgb() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(6, 8, 3), dtype=np.uint8)


class _Cfg(BaseModel):
    name: str = "rows"
    threshold: float = 0.5
    out: Path = Path("x/y")


def test_refuses_non_empty_folder_without_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty") as info:
        RunWriter(out)
    assert str(out) in str(info.value)
    assert "--overwrite" in str(info.value)
    assert (out / "notes.txt").read_text() == "mine"


def test_empty_existing_folder_is_accepted(tmp_path: Path) -> None:
    with RunWriter(tmp_path) as run:
        run.write_text("a.txt", "x")
    assert (tmp_path / "a.txt").read_text() == "x"


def test_out_path_is_a_file(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.write_text("x")
    with pytest.raises(ConfigError, match="not a folder") as info:
        RunWriter(out, overwrite=True)
    assert str(out) in str(info.value)


def test_parent_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "run"
    with pytest.raises(ConfigError) as info:
        RunWriter(out)
    assert str(out) in str(info.value)


def test_no_folder_before_first_write(tmp_path: Path) -> None:
    out = tmp_path / "a" / "run"
    with pytest.raises(RuntimeError, match="frame 0"), RunWriter(out, command="agrivision x"):
        raise RuntimeError("frame 0 failed")
    assert not out.exists()
    assert not (tmp_path / "a").exists()
    run = RunWriter(out)
    assert not out.exists()
    run.write_text("log.txt", "hello\n")
    assert (out / "log.txt").read_text() == "hello\n"
    run.close()


def test_overwrite_removes_previous_run_files_and_keeps_foreign(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with RunWriter(out) as run:
        run.write_text("summary.txt", "old")
        run.write_image("overlays/000001.png", _rgb())
        run.add_result({"frame": 1, "score": 0.5})
    assert (out / "overlays" / "000001.png").is_file()
    foreign = b"field notes \x00\xff\n"
    (out / "notes.txt").write_bytes(foreign)
    (out / "keep").mkdir()
    (out / "keep" / "data.bin").write_bytes(b"\x01")

    run = RunWriter(out, overwrite=True)
    # validation alone deletes nothing
    assert (out / "summary.txt").is_file() and (out / "overlays" / "000001.png").is_file()
    run.write_text("fresh.txt", "new")
    assert not (out / "summary.txt").exists()
    assert not (out / "results.csv").exists()
    assert not (out / "overlays").exists()
    assert (out / "notes.txt").read_bytes() == foreign
    assert (out / "keep" / "data.bin").read_bytes() == b"\x01"
    run.close()
    assert _manifest(out)["files"] == ["fresh.txt"]
    assert sorted(p.name for p in out.iterdir()) == sorted([MANIFEST_NAME, "fresh.txt", "keep", "notes.txt"])


def test_overwrite_without_manifest_keeps_foreign_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "results.csv").write_text("not ours")
    with RunWriter(out, overwrite=True) as run:
        run.write_text("a.txt", "x")
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "sub" / "results.csv").read_text() == "not ours"
    assert _manifest(out)["files"] == ["a.txt"]


def test_results_and_skipped_tables(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with RunWriter(out, results_name="rows.csv") as run:
        run.add_result({"frame": 0, "offset_m": 0.25, "label": "a,b"})
        run.add_result({"label": "c", "frame": 1, "offset_m": -0.5})
        run.skip(2, 1_700_000_000_000_000_000, "no depth\n  image\ttoo dark")
        run.skip("f3", None, "blurred")
        assert run.results[1] == {"label": "c", "frame": 1, "offset_m": -0.5}
        assert run.skipped == [(2, 1_700_000_000_000_000_000, "no depth image too dark"),
                               ("f3", None, "blurred")]
    assert _csv_rows(out / "rows.csv") == [["frame", "offset_m", "label"], ["0", "0.25", "a,b"],
                                           ["1", "-0.5", "c"]]
    assert _csv_rows(out / "skipped.csv") == [["frame", "stamp_ns", "reason"],
                                              ["2", "1700000000000000000", "no depth image too dark"],
                                              ["f3", "", "blurred"]]
    assert not (out / "results.csv").exists()
    man = _manifest(out)
    assert man["n_results"] == 2 and man["n_skipped"] == 2
    assert run.summary() == f"2 results, 2 skipped, 2 files in {out}"


def test_skipped_csv_only_when_something_skipped(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run") as run:
        run.add_result({"frame": 0})
    assert not (tmp_path / "run" / "skipped.csv").exists()
    assert "0 skipped" in run.summary()
    assert _manifest(tmp_path / "run")["n_skipped"] == 0


def test_mismatched_result_keys_raise(tmp_path: Path) -> None:
    run = RunWriter(tmp_path / "run")
    run.add_result({"frame": 0, "score": 1.0})
    with pytest.raises(ValueError, match="differ"):
        run.add_result({"frame": 1})
    with pytest.raises(ValueError, match="differ"):
        run.add_result({"frame": 1, "score": 1.0, "extra": 2})
    assert len(run.results) == 1
    run.close()
    assert len(_csv_rows(tmp_path / "run" / "results.csv")) == 2


def test_manifest_lists_exactly_written_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with RunWriter(out, command="agrivision rows label in out") as run:
        cfg_path = run.write_config(_Cfg())
        run.write_json("nested/info.json", {"b": 1, "a": [1, 2]})
        run.write_mask("masks/000001.png", np.eye(4, dtype=np.uint8))
        run.write_image("overlays/000001.jpg", _rgb())
        run.write_metrics({"f1": 0.9})
        with atomic_path(run.path("raw/points.npy")) as tmp:
            np.save(tmp, np.arange(3))
        run.record("raw/points.npy")
        run.add_result({"frame": 1})
        assert not run.complete
    assert run.complete
    expected = ["config.yaml", "nested/info.json", "masks/000001.png", "overlays/000001.jpg", "metrics.json",
                "raw/points.npy", "results.csv"]
    man = _manifest(out)
    assert man["files"] == expected == run.written
    assert man["complete"] is True
    assert man["command"] == "agrivision rows label in out"
    assert man["agrivision"] == agrivision.__version__
    assert man["started"] <= man["finished"]
    on_disk = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert on_disk == sorted([*expected, MANIFEST_NAME])
    assert yaml.safe_load(cfg_path.read_text()) == {"name": "rows", "threshold": 0.5, "out": "x/y"}
    assert list(yaml.safe_load(cfg_path.read_text())) == ["name", "threshold", "out"]
    np.testing.assert_array_equal(read_mask_png(out / "masks/000001.png"), np.eye(4, dtype=np.uint8))
    assert read_image(out / "overlays/000001.jpg").shape == (6, 8, 3)
    assert np.load(out / "raw/points.npy").tolist() == [0, 1, 2]
    assert is_complete_run(out)


def test_exception_leaves_incomplete_manifest_with_results(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(KeyError), RunWriter(out, flush_interval_s=3600) as run:
        run.add_result({"frame": 0, "ok": True})
        run.add_result({"frame": 1, "ok": False})
        run.skip(2, 5, "bad")
        raise KeyError("boom")
    man = _manifest(out)
    assert man["complete"] is False
    assert man["files"] == ["results.csv", "skipped.csv"]
    assert _csv_rows(out / "results.csv") == [["frame", "ok"], ["0", "True"], ["1", "False"]]
    assert _csv_rows(out / "skipped.csv")[1] == ["2", "5", "bad"]
    assert not is_complete_run(out)


def test_flush_interval(tmp_path: Path) -> None:
    slow = RunWriter(tmp_path / "slow", flush_interval_s=3600)
    slow.add_result({"frame": 0})
    assert not (tmp_path / "slow" / "results.csv").exists()
    fast = RunWriter(tmp_path / "fast", flush_interval_s=0)
    fast.add_result({"frame": 0})
    fast.add_result({"frame": 1})
    assert len(_csv_rows(tmp_path / "fast" / "results.csv")) == 3
    assert _manifest(tmp_path / "fast")["complete"] is False
    slow.close()
    fast.close()
    assert len(_csv_rows(tmp_path / "slow" / "results.csv")) == 2
    assert is_complete_run(tmp_path / "fast")


def test_metrics_nan_becomes_null(tmp_path: Path) -> None:
    with RunWriter(tmp_path / "run") as run:
        run.write_metrics({"iou": math.nan, "rmse": np.float32(np.inf), "per_class": np.array([0.5, np.nan]),
                           "n": np.int64(3)})
    text = (tmp_path / "run" / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"iou": None, "n": 3, "per_class": [0.5, None], "rmse": None}
    assert text.index('"iou"') < text.index('"n"') < text.index('"per_class"')


def test_bad_relpaths_and_closed_writer(tmp_path: Path) -> None:
    run = RunWriter(tmp_path / "run")
    for bad in ("../escape.txt", "/abs.txt", MANIFEST_NAME, ""):
        with pytest.raises(ValueError):
            run.write_text(bad, "x")
    run.write_text("ok.txt", "x")
    run.close()
    with pytest.raises(RuntimeError, match="closed"):
        run.write_text("late.txt", "x")
    assert not (tmp_path / "escape.txt").exists()


def test_is_complete_run_without_manifest(tmp_path: Path) -> None:
    assert not is_complete_run(tmp_path / "missing")
    (tmp_path / MANIFEST_NAME).write_text("{not json")
    assert not is_complete_run(tmp_path)
