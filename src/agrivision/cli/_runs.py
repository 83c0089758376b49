"""What every per-frame command does with its run: skipped frames, dropped readings, the summary."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from itertools import chain
from pathlib import Path
from typing import Annotated, Any

import typer

from agrivision.errors import ConfigError
from agrivision.io.runs import RunWriter
from agrivision.sources.frames import DroppedReading, SkippedFrame

DROPPED_NAME = "dropped.csv"
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar and no summary line "
                                           "(for scripts and CI; errors and warnings still go to stderr).")]
OutBagOption = Annotated[Path | None, typer.Option(
    "--out-bag", help="Also write the results as ROS 2 messages beside the input images, stamped like "
                      "them, into this new MCAP rosbag2 (Foxglove, ros2 bag play; topics in docs/formats.md).")]
#: Skipped frames listed on stderr; the rest are counted (and all are in skipped.csv).
MAX_LISTED = 20


class Ticker:
    """What :func:`progress_bar` yields: call it to advance one step; :meth:`set` for a known
    count; :meth:`note` for a line printed above the bar (both no-ops when quiet)."""

    def __init__(self, bar: Any = None, task: Any = None) -> None:
        self._bar, self._task = bar, task

    def __call__(self) -> None:
        if self._bar is not None:
            self._bar.update(self._task, advance=1)

    def set(self, done: int, total: int | None = None, **fields: Any) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total, **fields)

    def note(self, line: str) -> None:
        if self._bar is not None:  # as given: paths and error text may hold [brackets], not markup
            self._bar.console.print(line, markup=False, highlight=False, soft_wrap=True)


@contextmanager
def progress_bar(description: str, quiet: bool, total: int | None = None,
                 fields: dict[str, Any] | None = None) -> Iterator[Ticker]:
    """A rich progress bar on stderr, gone when done (none with ``quiet``): steps done, total,
    time left and any ``fields`` (``{"loss": nan}`` shows ``loss 0.123`` as :meth:`Ticker.set`
    updates it)."""
    if quiet:
        yield Ticker()
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns: list[Any] = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn()]
    columns += [TextColumn(f"{name} {{task.fields[{name}]:.3f}}") for name in fields or {}]
    with Progress(*columns, TimeRemainingColumn(), transient=True, console=Console(stderr=True)) as bar:
        yield Ticker(bar, bar.add_task(description, total=total, **(fields or {})))


def say(quiet: bool, line: str) -> None:
    """Print a summary line unless ``quiet``."""
    if not quiet:
        typer.echo(line)


def record_skips(writer: RunWriter, *skipped: Iterable[SkippedFrame],
                 dropped: Iterable[DroppedReading] = ()) -> list[SkippedFrame]:
    """List the frames the source and the runner skipped (stderr, and skipped.csv) and the
    readings that were dropped (dropped.csv); returns the skipped frames in source order.

    A run without any result writes neither table: its folder stays as it was (the command then
    fails with the first reason)."""
    frames = sorted(chain(*skipped), key=lambda s: s.index)
    keep = bool(writer.results)
    for k, s in enumerate(frames):
        if keep:
            writer.skip(s.name, s.stamp_ns, s.reason)
        if k < MAX_LISTED:
            stamp = "" if s.stamp_ns is None else f", {s.stamp_ns} ns"
            typer.echo(f"skipped frame {s.index} ({s.name}{stamp}): {s.reason}", err=True)
    if len(frames) > MAX_LISTED:
        where = " (all in skipped.csv)" if keep else ""
        typer.echo(f"... and {len(frames) - MAX_LISTED} more skipped frames{where}", err=True)
    readings = list(dropped)
    if readings and keep:
        table = io.StringIO()
        rows = csv.writer(table, lineterminator="\n")
        rows.writerow(["source", "stamp_ns", "reason"])
        rows.writerows([d.source, "" if d.stamp_ns is None else d.stamp_ns, d.reason] for d in readings)
        writer.write_text(DROPPED_NAME, table.getvalue())
        typer.echo(f"dropped {len(readings)} readings (invalid messages, unusable GNSS fixes): "
                   f"see {DROPPED_NAME}", err=True)
    return frames


def no_frame_error(path: Path, skipped: list[SkippedFrame], what: str) -> ConfigError:
    """The error of a run in which no frame could be used."""
    first = skipped[0].reason if skipped else "no images"
    return ConfigError(f"{path}: no frame could be {what} (first reason: {first})")


def write_run_metrics(writer: RunWriter, skipped: list[SkippedFrame], dropped: Iterable[DroppedReading],
                      **extra: object) -> dict[str, object]:
    """metrics.json of a per-frame run: frames used, skipped, readings dropped, and ``extra``."""
    metrics: dict[str, object] = {"frames.used": len(writer.results), "frames.skipped": len(skipped),
                                  "readings.dropped": len(list(dropped)), **extra}
    writer.write_metrics(metrics)
    return metrics
