"""`agrivision batch COMMAND... INPUT... -o OUT_DIR`: one per-input command over many inputs on a
Dask cluster (the engine is :mod:`agrivision.batch`; this module parses the command line, turns
each input into the per-input command's own command line and runs it on a worker)."""

from __future__ import annotations

import io
import os
import threading
import time
import typing
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperCommand

from agrivision.batch import BatchJob, JobOutcome, one_line
from agrivision.cli._runs import QuietOption, progress_bar, say
from agrivision.cli.app import EXIT_USER_ERROR, app
from agrivision.errors import ConfigError


@dataclass(frozen=True)
class PerInputCommand:
    """A command that ``batch`` can run once per input.

    Attributes:
        path: its words below ``agrivision`` (``("rows", "detect")``).
        leading: positional arguments before the input, the same for every input (``segment``'s
            CHECKPOINT).
        seeds: the inputs are seeds (``--seed N``), not paths (``sim field``).
    """

    path: tuple[str, ...]
    leading: int = 0
    seeds: bool = False


#: What `agrivision batch` runs, by the words the user types.
PER_INPUT_COMMANDS = {
    "label": PerInputCommand(("label",)),
    "guide": PerInputCommand(("guide",)),
    "rows detect": PerInputCommand(("rows", "detect")),
    "segment": PerInputCommand(("segment",), leading=1),
    "map": PerInputCommand(("map", "build")),
    "map build": PerInputCommand(("map", "build")),
    "stalks measure": PerInputCommand(("stalks", "measure")),
    "sim field": PerInputCommand(("sim", "field"), seeds=True),
}
#: Options of the per-input commands that the batch sets itself, with the reason.
_BATCH_OWNS = {
    "--out": "the batch gives every input its own folder in -o OUT_DIR",
    "-o": "the batch gives every input its own folder in -o OUT_DIR",
    "--out-bag": "one results bag cannot hold every input's results; run the command alone for a bag",
    "--seed": "the seeds are the batch's inputs (sim field 0 1 2 or 0-9)",
    "--no-overwrite": "the batch decides per input (--overwrite on the batch redoes complete outputs)",
}


# --------------------------------------------------------------------------- the command line

def _command_names() -> str:
    return ", ".join(name for name in PER_INPUT_COMMANDS if name != "map build")


@cache
def _root_command() -> Any:
    """The click command of the whole ``agrivision`` app (built once per process)."""
    from agrivision.cli import app as registered  # every command module registered

    return typer.main.get_command(registered)


def _leaf_command(path: tuple[str, ...]) -> Any:
    command = _root_command()
    for word in path:
        command = command.commands[word]
    return command


def _resolve(arguments: list[str]) -> tuple[str, PerInputCommand, list[str]]:
    """``(name, command, rest)`` from the leading words of ``arguments``."""
    if not arguments:
        raise ConfigError(f"COMMAND: missing; expected one of: {_command_names()}")
    for words in (2, 1):  # the longest name first: "map build" before "map"
        name = " ".join(arguments[:words])
        if len(arguments) >= words and name in PER_INPUT_COMMANDS:
            return name, PER_INPUT_COMMANDS[name], arguments[words:]
    given = " ".join(arguments[:2]) if arguments[0] in {"rows", "stalks", "sim"} else arguments[0]
    raise ConfigError(f"COMMAND: '{given}' is not a per-input command; expected one of: {_command_names()}")


def _names_a_path(annotation: Any) -> bool:
    return annotation is Path or any(_names_a_path(a) for a in typing.get_args(annotation))


def _is_path_param(param: Any) -> bool:
    descriptor = getattr(param, "type_descriptor", None)
    return descriptor is not None and _names_a_path(descriptor.annotation)


def _absolute(value: str) -> str:
    # A worker may run in another folder (or on another machine with the same shared file system).
    return os.path.abspath(value)


def _split_arguments(name: str, command: Any, tokens: list[str]) -> tuple[list[str], list[str]]:
    """``(positionals, options)`` of the tokens after the command's name, read with the command's
    own options (which take a value, which are flags), so an option's value is never mistaken for
    an input wherever it stands. Path-valued options are made absolute."""
    options: dict[str, Any] = {}
    for param in command.params:
        if param.param_type_name == "option":
            for opt in [*param.opts, *param.secondary_opts]:
                options[opt] = param
    positionals: list[str] = []
    passed: list[str] = []
    k = 0
    while k < len(tokens):
        token = tokens[k]
        k += 1
        if token == "--":
            positionals += tokens[k:]
            break
        if not token.startswith("-") or token == "-":
            positionals.append(token)
            continue
        opt, eq, value = token.partition("=")
        if opt in _BATCH_OWNS:
            raise ConfigError(f"{opt}: not for `agrivision batch {name}`: {_BATCH_OWNS[opt]}")
        param = options.get(opt)
        if param is None:
            raise ConfigError(f"{opt}: not an option of `agrivision {name}` (see `agrivision {name} --help`)")
        if param.is_flag or param.count:
            if eq:
                raise ConfigError(f"{opt}: a flag of `agrivision {name}`; it takes no value (got '{token}')")
            passed.append(opt)
            continue
        values = [value] if eq else tokens[k:k + param.nargs]
        if not eq:
            k += param.nargs
        if len(values) < param.nargs:
            raise ConfigError(f"{opt}: expected a value (an option of `agrivision {name}`)")
        passed += [opt, *(_absolute(v) if _is_path_param(param) else v for v in values)]
    return positionals, passed


def _leading_values(command: Any, values: list[str]) -> list[str]:
    arguments = [p for p in command.params if p.param_type_name == "argument"]
    return [_absolute(v) if _is_path_param(p) else v for p, v in zip(arguments, values, strict=False)]


def build_jobs(arguments: list[str], out_dir: Path, redo: bool = False) -> tuple[str, list[BatchJob]]:
    """The per-input command's name and one job per input: its output folder in ``out_dir``
    (named by :func:`agrivision.batch.output_names`, or ``seed-N``) and its command line.

    Raises:
        ConfigError: an unknown command, no inputs, an input given twice, an option the command
            does not have (or that the batch sets itself), or options the command's parser refuses.
    """
    from agrivision.batch import has_incomplete_run, output_names, parse_seeds

    name, spec, rest = _resolve(arguments)
    command = _leaf_command(spec.path)
    positionals, passed = _split_arguments(name, command, rest)
    if len(positionals) < spec.leading:
        raise ConfigError(f"{name}: expected its CHECKPOINT before the inputs (batch {name} CKPT INPUT...)")
    leading = _leading_values(command, positionals[:spec.leading])
    inputs = positionals[spec.leading:]
    what = "SEED" if spec.seeds else "INPUT"
    if not inputs:
        raise ConfigError(f"{what}: no inputs given after `{name}` (expected at least one "
                          f"{'seed, e.g. 0 1 2 or 0-9' if spec.seeds else 'bag, episode or folder'})")
    out_root = out_dir.absolute()
    if spec.seeds:
        seeds = parse_seeds(inputs)
        given = [str(s) for s in seeds]
        names = [f"seed-{s}" for s in seeds]
        per_input = [["--seed", str(s)] for s in seeds]
    else:
        absolute = [_absolute(p) for p in inputs]
        twice = next((p for k, p in enumerate(inputs) if absolute[k] in absolute[:k]), None)
        if twice is not None:
            raise ConfigError(f"INPUT {twice}: given twice")
        given, names = list(inputs), output_names(inputs)
        per_input = [[*leading, p] for p in absolute]
    jobs = []
    for shown, folder, input_args in zip(given, names, per_input, strict=True):
        output = out_root / folder
        # An earlier attempt that did not finish (interrupted, failed after its first file) is
        # replaced: its manifest lists its files, and --overwrite deletes only those.
        again = ["--overwrite"] if redo or has_incomplete_run(output) else []
        args = (*spec.path, *input_args, "--out", str(output), "--quiet", *passed, *again)
        jobs.append(BatchJob(shown, output, args))
    _check_parses(name, command, jobs[0])
    return name, jobs


def _check_parses(name: str, command: Any, job: BatchJob) -> None:
    """Parse the first job's command line as the command will, so an option value the command
    refuses (a missing required option, a number that is not one) fails the batch at once
    instead of every input on the cluster."""
    from typer._click.exceptions import ClickException

    words = len(PER_INPUT_COMMANDS[name].path)
    try:
        command.make_context(f"agrivision {name}", list(job.args[words:]))
    except ClickException as err:
        raise ConfigError(f"{name}: {one_line(err.format_message())}") from None


# --------------------------------------------------------------------------- on the worker

#: One command at a time per worker process: its stdout / stderr are captured by redirecting the
#: process's streams, and the commands were written to own their process.
_ONE_RUN_AT_A_TIME = threading.Lock()


def _error_line(stderr: str, code: int) -> str:
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("agrivision: error:")]
    if errors:
        return errors[-1]
    return lines[-1] if lines else f"agrivision: exit code {code}"


def run_in_worker(job: BatchJob) -> JobOutcome:
    """Run the job's command line in this process, as ``agrivision ARGS...`` would; the error is
    the one line the command prints (``agrivision: error: ...``).

    Why in-process and not a subprocess per input: a new process pays for Python, typer, numpy,
    OpenCV, Open3D and torch imports (about 3 s for `rows detect` on this machine, against tenths
    of a second of work on a small bag), and a worker keeps them warm from one input to the next.
    The price is isolation: a crash in a C extension takes the worker with it; Dask's nanny starts
    a new one and the input is reported failed (KilledWorker) after the scheduler's retries.
    """
    from typer._click.exceptions import ClickException

    command = _root_command()
    stdout, stderr = io.StringIO(), io.StringIO()
    with _ONE_RUN_AT_A_TIME, redirect_stdout(stdout), redirect_stderr(stderr):
        started = time.perf_counter()
        try:
            code = command.main(args=list(job.args), prog_name="agrivision", standalone_mode=False)
            error = _error_line(stderr.getvalue(), code) if isinstance(code, int) and code != 0 else None
        except ClickException as err:  # the command's parser refused an argument of this input
            error = one_line(f"agrivision: error: {err.format_message()}")
        except Exception as err:  # a bug, not a user's mistake: the summary gets its one line
            error = one_line(f"{type(err).__name__}: {err}")
        seconds = time.perf_counter() - started
    return JobOutcome(error, seconds)


# --------------------------------------------------------------------------- the command

class _UsageErrorsAsOneLine(TyperCommand):
    """The batch's own options refused by the parser (``--workers abc``) are one line too, like
    every other bad batch parameter."""

    def make_context(self, info_name: str | None, args: list[str], parent: Any = None, **extra: Any) -> Any:
        from typer._click.exceptions import UsageError

        try:
            return super().make_context(info_name, args, parent=parent, **extra)
        except UsageError as err:
            raise ConfigError(f"batch: {one_line(err.format_message())}") from None


@app.command(cls=_UsageErrorsAsOneLine,
             context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def batch(
    arguments: Annotated[list[str] | None, typer.Argument(
        metavar="COMMAND... INPUT...", show_default=False,
        help="A per-input command (label, guide, rows detect, segment CKPT, map, stalks measure, sim "
             "field), then its inputs: bags, episodes or folders; seeds for sim field (0 1 2, or 0-9). "
             "Options that batch does not know are given to every run.")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder: one run folder per input, "
                                             "named after it, and summary.csv.", show_default=False)] = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes of the local Dask cluster (1 thread "
                                                "each; default: one per CPU, at most one per input).",
                                                show_default=False)] = None,
    scheduler: Annotated[str | None, typer.Option(help="Address of an existing Dask cluster's scheduler "
                                                  "(tcp://HOST:8786) instead of a local cluster; its "
                                                  "workers need agrivision and the same paths.",
                                                  show_default=False)] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo inputs whose output is complete too "
                                            "(replacing what those runs wrote).")] = False,
    quiet: QuietOption = False,
) -> None:
    """Run a per-input command over many inputs on a Dask cluster (pip install agrivision with
    the cluster extra): one run folder per input in OUT_DIR and OUT_DIR/summary.csv (input, output,
    status done / skipped / failed, seconds, error).

    A failed input is listed with the one-line error the command alone prints, and the batch goes
    on. A rerun skips the inputs whose folder holds a complete run and redoes the rest.

    Exit code: 0 when every input is done or skipped; 2 when any input failed, or for a bad batch
    parameter.

    Examples:
        agrivision batch rows detect a.bag b/ c/ -o out --workers 2 --method pf
        agrivision batch segment cnn/best.pt day1/images day2/images -o masks --resize
        agrivision batch sim field 0-9 -o episodes --preset carrot --frames 40
        agrivision batch label runs/*/bag -o labels --scheduler tcp://10.0.0.5:8786 --rowmap rows.geojson
    """
    from agrivision.batch import BatchSummary, run_batch, write_summary

    if out is None:
        raise ConfigError("--out: missing; expected the batch's output folder (-o OUT_DIR)")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers: expected at least 1 worker, got {workers}")
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers: applies to the local cluster only; the cluster at --scheduler has "
                          "its own workers")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: output path exists and is not a folder")
    name, jobs = build_jobs(list(arguments or []), out, redo=overwrite)
    order = {job.output: k for k, job in enumerate(jobs)}
    summary = BatchSummary()

    def write() -> Path:
        return write_summary(out, sorted(summary.results, key=lambda r: order[r.job.output]))

    try:
        with progress_bar(f"batch {name}", quiet, total=len(jobs)) as advance:
            for result in run_batch(jobs, run_in_worker, workers=workers, scheduler=scheduler, redo=overwrite):
                summary.results.append(result)
                if result.status == "failed":
                    _tell(advance, quiet, f"failed {result.job.input}: {result.error}")
                advance()
    except BaseException:  # an interrupted batch still lists what finished
        if summary.results:
            write()
        raise
    summary.results.sort(key=lambda r: order[r.job.output])
    summary_path = write()
    failed = summary.count("failed")
    say(quiet, f"batch {name}: {summary.count('done')} done, {summary.count('skipped')} skipped, {failed} "
               f"failed of {len(jobs)} inputs -> {summary_path}")
    if failed:
        typer.echo(f"agrivision: error: batch {name}: {failed} of {len(jobs)} inputs failed "
                   f"(listed in {summary_path})", err=True)
        raise typer.Exit(EXIT_USER_ERROR)


def _tell(advance: Any, quiet: bool, line: str) -> None:
    if quiet:  # errors still go to stderr
        typer.echo(line, err=True)
    else:
        advance.note(line)


__all__ = ["PER_INPUT_COMMANDS", "build_jobs", "run_in_worker"]
