"""``agrivision report``: one self-contained HTML page from run folders.

Per paper a section (id ``paper-<key>``, every paper of :data:`PAPERS_FILE` even without a run)
holding its runs: our figures beside the paper's, pass / miss against each goal, the figures
the run wrote and plots drawn from its numbers, run time, configuration and versions. Runs of
no known experiment go to a last section with what could not be read.
"""

from __future__ import annotations

import platform
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from agrivision.errors import ConfigError
from agrivision.io.atomic import write_text_atomic
from agrivision.report.figures import embed_png, paper_chart, width_histogram
from agrivision.report.papers import PAPERS_FILE, Row, paper_table
from agrivision.report.runs import RunRecord, read_run

TEMPLATE = "report.html.j2"
#: Packages whose versions the report lists (read from their metadata, not imported).
VERSIONED = ("agrivision", "numpy", "opencv-python-headless", "torch", "torchvision", "onnxruntime",
             "open3d-cpu", "rosbags")
#: Numbers of a run of no known experiment shown, at most.
MAX_LOOSE_METRICS = 40


@dataclass
class RowView:
    what: str
    ours: str
    paper: str
    goal: str
    status: str  # "met", "missed", "no value" or "" (no goal)


@dataclass
class Figure:
    caption: str
    uri: str


@dataclass
class RunView:
    name: str
    path: str
    title: str
    command: str
    written: str
    rows: list[RowView] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    config_text: str | None = None
    manifest: dict[str, Any] = field(default_factory=dict)
    timings: list[tuple[str, str]] = field(default_factory=list)
    loose: list[tuple[str, str]] = field(default_factory=list)

    @property
    def goals_met(self) -> int:
        return sum(r.status == "met" for r in self.rows)

    @property
    def goals(self) -> int:
        return sum(r.status != "" for r in self.rows)


@dataclass
class PaperView:
    key: str
    cite: str
    title: str
    package: str
    runs: list[RunView] = field(default_factory=list)


def _fmt(value: float | None) -> str:
    if value is None:
        return "—"
    if value.is_integer() and abs(value) < 1e9:
        return str(int(value))
    magnitude = abs(value)
    if magnitude >= 100:
        return f"{value:.1f}"
    if magnitude >= 1:
        return f"{value:.2f}"
    return f"{value:.3f}"


def _row_view(row: Row, record: RunRecord) -> tuple[RowView, float | None]:
    raw = record.value(row.key)
    ours = None if raw is None else raw * row.scale
    unit = f" {row.unit}" if row.unit else ""
    paper = "—" if row.paper is None else (f"{row.paper:g}{unit}" if isinstance(row.paper, float | int)
                                           else str(row.paper))
    status = ""
    if row.goal is not None:
        met = row.goal.met(ours)
        status = "no value" if met is None else ("met" if met else "missed")
    return RowView(row.what, "—" if ours is None else _fmt(ours) + unit, paper,
                   f"{row.goal}{unit}" if row.goal else "", status), ours


def run_view(record: RunRecord) -> RunView:
    """What the page shows of one run: rows beside the paper with goal status, figures, problems."""
    table = paper_table()
    exp = table.experiments.get(record.experiment or "")
    view = RunView(name=record.path.name or str(record.path), path=str(record.path),
                   title=exp.title if exp else "run of no known experiment", command=exp.command if exp else "",
                   written=record.written, problems=list(record.problems), config_text=record.config_text,
                   manifest=record.manifest)
    chart: tuple[list[str], list[float], list[float], list[str]] = ([], [], [], [])
    if exp is not None and record.metrics is not None:
        missing = []
        for row in exp.rows:
            row_view, ours = _row_view(row, record)
            view.rows.append(row_view)
            if ours is None:
                missing.append(row.key)
            elif isinstance(row.paper, float | int):
                for target, value in zip(chart, (row.what, ours, float(row.paper), row.unit), strict=True):
                    target.append(value)  # type: ignore[attr-defined]
        if missing:
            view.problems.append(f"metrics.json has no number for {', '.join(missing)}")
    elif record.metrics is not None:
        numbers = [(k, _fmt(record.value(k))) for k in sorted(record.metrics) if record.value(k) is not None]
        view.loose = numbers[:MAX_LOOSE_METRICS]
    if record.metrics is not None:
        run_seconds = record.value("run_seconds")
        if run_seconds is not None:
            view.timings.append(("whole run", f"{run_seconds:.1f} s"))
        for key in sorted(k for k in record.metrics if k.startswith("timings_s.")):
            seconds = record.value(key)
            if seconds is not None:
                view.timings.append((key.removeprefix("timings_s."), f"{seconds:.1f} s"))
    if chart[0]:
        view.figures.append(Figure("ours beside the paper's figures", paper_chart(*chart)))
    stalks_csv = record.path / "stalks.csv"
    if record.experiment == "stalknet" and stalks_csv.is_file():
        try:
            uri = width_histogram(stalks_csv)
        except OSError as err:
            view.problems.append(f"{stalks_csv}: unreadable ({err})")
        else:
            if uri is not None:
                view.figures.append(Figure("widths of the counted stalks (stalks.csv)", uri))
    for png in record.figures:
        try:
            view.figures.append(Figure(png.name, embed_png(png)))
        except OSError as err:
            view.problems.append(f"{png}: not an image Pillow reads ({type(err).__name__})")
    return view


def _versions() -> list[tuple[str, str]]:
    out = [("python", platform.python_version())]
    for name in VERSIONED:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, "not installed"))
    return out


def build_report(run_dirs: Sequence[str | Path], out_path: str | Path, title: str = "agrivision report",
                 command: str = "") -> tuple[Path, list[RunRecord]]:
    """Render the report of ``run_dirs`` into ``out_path`` (written atomically).

    Args:
        run_dirs: run folders (experiment outputs with ``metrics.json``).
        out_path: the ``.html`` file.
        title: the page's title.
        command: the command that made the page (shown under the title; "" for none).

    Returns:
        the file written and the runs as read (their ``problems`` say what was missing).

    Raises:
        ConfigError: no run folders given, or none of them is a readable folder (the message
            names them).
    """
    from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

    if not run_dirs:
        raise ConfigError("report: expected at least one run folder")
    records = [read_run(p) for p in run_dirs]
    if not any(r.readable for r in records):
        raise ConfigError(f"report: no readable run folder among {', '.join(str(p) for p in run_dirs)}")
    table = paper_table()
    papers = {key: PaperView(key, p.cite, p.title, p.package) for key, p in table.papers.items()}
    others: list[RunView] = []
    for record in records:
        if not record.readable:
            others.append(RunView(name=str(record.path), path=str(record.path), title="not a folder",
                                  command="", written="", problems=list(record.problems)))
            continue
        exp = table.experiments.get(record.experiment or "")
        (papers[exp.paper].runs if exp else others).append(run_view(record))
    env = Environment(loader=PackageLoader("agrivision.report", "templates"),
                      autoescape=select_autoescape(["html", "j2"]), undefined=StrictUndefined,
                      trim_blocks=True, lstrip_blocks=True)
    html = env.get_template(TEMPLATE).render(
        title=title, papers=list(papers.values()), others=others, versions=_versions(),
        generated=datetime.now(UTC).isoformat(timespec="seconds"), papers_file=PAPERS_FILE, command=command)
    target = Path(out_path)
    if target.parent and not target.parent.exists():
        target.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(target, html)
    return target, records


def report_sections(records: Iterable[RunRecord]) -> dict[str, int]:
    """How many runs of each paper ``records`` hold (by paper key; ``"other"`` for the rest)."""
    table = paper_table()
    counts: dict[str, int] = dict.fromkeys(table.papers, 0)
    counts["other"] = 0
    for record in records:
        exp = table.experiments.get(record.experiment or "")
        counts[exp.paper if exp else "other"] += 1
    return counts


__all__ = ["build_report", "report_sections", "run_view", "RunView", "RowView", "TEMPLATE"]
