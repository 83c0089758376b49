"""agrivision report: rows beside the papers, goals met / missed, damaged runs still shown."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agrivision.cli import app
from agrivision.errors import ConfigError
from agrivision.io.masks import write_image
from agrivision.report import Goal, build_report, guess_experiment, paper_table, read_run
from agrivision.report.render import run_view

SRC = Path(__file__).resolve().parents[2] / "src" / "agrivision"


def _run(folder: Path, metrics: dict | str | None, png: bool = False) -> Path:
    folder.mkdir(parents=True)
    if isinstance(metrics, dict):
        (folder / "metrics.json").write_text(json.dumps(metrics))
    elif isinstance(metrics, str):
        (folder / "metrics.json").write_text(metrics)
    (folder / "config.yaml").write_text("stalk_detector:\n  model: fasterrcnn-mobilenetv3-fpn\n")
    if png:
        write_image(folder / "overlay_000000.png", np.full((30, 40, 3), 200, np.uint8))
    return folder


def test_goal_known_values():
    assert Goal(op=">=", target=0.95).met(0.95) is True
    assert Goal(op=">=", target=0.95).met(0.9499) is False
    assert Goal(op="<=", target=1.0).met(1.54) is False
    assert Goal(op="<=", target=1.0).met(float("nan")) is None
    assert Goal(op="<", target=1.0).met(None) is None


def test_every_experiment_that_writes_metrics_has_a_section():
    """Each experiment's name in write_results(..., experiment=NAME) is an entry of papers.yaml."""
    named = set()
    for module in (SRC / "experiments").glob("*.py"):
        named |= set(re.findall(r'experiment="([a-z_0-9]+)"', module.read_text()))
    assert named and named <= set(paper_table().experiments)


def test_rows_beside_the_paper_and_goal_status(tmp_path):
    folder = _run(tmp_path / "stalknet", {"experiment": "stalknet", "count.r2": 0.97, "width.mae_mm": 1.54,
                                          "detection.ap50": None, "seconds_per_image": 0.97,
                                          "timings_s.train_detector_rotated_s": 1330.0, "run_seconds": 4321.0},
                  png=True)
    view = run_view(read_run(folder))
    rows = {r.what: r for r in view.rows}
    assert rows["count per range, R^2"].status == "met" and rows["count per range, R^2"].ours == "0.970"
    assert rows["count per range, R^2"].paper == "0.88"
    width = rows["width MAE at 12 in, the networks' masks"]
    assert (width.status, width.ours, width.paper, width.goal) == ("missed", "1.54 mm", "2.76 mm", "<= 1 mm")
    assert rows["detection AP50"].status == "no value" and rows["detection AP50"].ours == "—"
    assert (view.goals_met, view.goals) == (1, 3)  # count met; width missed; AP50 absent (speed: benchmarks)
    assert view.timings == [("whole run", "4321.0 s"), ("train_detector_rotated_s", "1330.0 s")]
    assert any("detection.ap50" in p for p in view.problems)  # the null metric is named
    captions = [f.caption for f in view.figures]
    assert "overlay_000000.png" in captions and "ours beside the paper's figures" in captions
    assert all(f.uri.startswith("data:image/png;base64,") for f in view.figures)


def test_scaled_units(tmp_path):
    folder = _run(tmp_path / "g", {"experiment": "guidance_labels", "gt_masks.lateral_mae_m": 0.0083,
                                   "gt_masks.yaw_mae_deg": 0.6})
    rows = {r.what: r for r in run_view(read_run(folder)).rows}
    assert rows["lateral MAE, ground-truth masks"].ours == "0.830 cm"
    assert rows["lateral MAE, ground-truth masks"].status == "met"
    assert rows["yaw MAE, ground-truth masks"].status == "missed"


def test_old_runs_are_recognised_by_their_keys():
    assert guess_experiment({"crda_mean": 0.6, "crda_median": 0.7, "n_images": 3}) == "crbd"
    assert guess_experiment({"unrelated": 1}) is None


def test_damaged_runs_still_render(tmp_path):
    good = _run(tmp_path / "good", {"experiment": "crbd", "crda_mean": 0.61, "crda_median": 0.7})
    missing = _run(tmp_path / "missing", None)
    broken = _run(tmp_path / "broken", "{not json")
    listed = _run(tmp_path / "listed", "[1, 2]")
    page, records = build_report([good, missing, broken, listed, tmp_path / "absent"], tmp_path / "r.html")
    html = page.read_text()
    assert f"{missing / 'metrics.json'}: missing" in html
    assert f"{broken / 'metrics.json'}: not valid JSON" in html
    assert "expected a JSON object, got list" in html
    assert f"{tmp_path / 'absent'}: not a folder" in html
    assert 'id="paper-halmetschlager"' in html and "0.610" in html
    assert [r.experiment for r in records] == ["crbd", None, None, None, None]
    # Every paper has its section, with or without a run; nothing is fetched from elsewhere.
    for key in paper_table().papers:
        assert f'id="paper-{key}"' in html
    assert not re.search(r'(src|href)="(https?:)?//', html)


def test_no_readable_run_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="no readable run folder"):
        build_report([tmp_path / "nothing"], tmp_path / "r.html")
    result = CliRunner().invoke(app, ["report", str(tmp_path / "nothing"), "-o", str(tmp_path / "r.html")])
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0 and "no readable run folder" in result.output
    assert not (tmp_path / "r.html").exists()


def test_cli_writes_the_page_and_warns_of_problems(tmp_path):
    good = _run(tmp_path / "good", {"experiment": "crbd", "crda_mean": 0.9, "crda_median": 0.92})
    missing = _run(tmp_path / "missing", None)
    result = CliRunner().invoke(app, ["report", str(good), str(missing), "-o", str(tmp_path / "r.html")])
    assert result.exit_code == 0, result.output
    assert "metrics.json: missing" in result.output and "wrote" in result.output
    html = (tmp_path / "r.html").read_text()
    assert html.count('class="met"') == 1  # CRDA 0.9 >= 0.85
