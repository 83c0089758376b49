"""The papers' figures and our goals, read from one data file (:data:`PAPERS_FILE`).

The file says, per experiment (named as ``metrics.json``'s ``experiment`` key, the module name
in :mod:`agrivision.experiments`), which paper it reproduces and which rows of our metrics sit
beside which figure of the paper, and the goal each row is held to. The numbers are the ones
docs/experiments.md quotes; templates hold none.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from functools import cache
from importlib import resources
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from agrivision.errors import DataFormatError

#: The data file, inside this package.
PAPERS_FILE = "papers.yaml"

_COMPARE: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt,
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Paper(_Strict):
    """One of the papers agrivision implements."""

    cite: str = Field(description="authors and year, as users read it")
    title: str
    package: str = Field(description="the agrivision package that holds its method")


class Goal(_Strict):
    """A goal an issue set for a metric: ``value op target``."""

    op: Literal[">=", "<=", ">", "<"]
    target: float

    def met(self, value: float | None) -> bool | None:
        """Whether ``value`` meets the goal (None where there is no finite value)."""
        if value is None or not math.isfinite(value):
            return None
        return _COMPARE[self.op](value, self.target)

    def __str__(self) -> str:
        return f"{self.op} {self.target:g}"


class Row(_Strict):
    """One metric of ours beside the paper's figure for it."""

    key: str = Field(description="dotted key in metrics.json")
    what: str
    unit: str = ""
    scale: float = Field(1.0, description="our value is shown multiplied by this (e.g. 100 for cm from m)")
    paper: float | str | None = Field(None, description="the paper's figure (None: the paper has none)")
    goal: Goal | None = None


class Experiment(_Strict):
    """An experiment's section of the report."""

    paper: str
    title: str
    command: str = Field(description="the command that runs it")
    rows: tuple[Row, ...]


class PaperTable(_Strict):
    """The whole data file."""

    papers: dict[str, Paper]
    experiments: dict[str, Experiment]


@cache
def paper_table() -> PaperTable:
    """The papers' figures and goals (:data:`PAPERS_FILE`), validated (cached)."""
    text = resources.files(__package__).joinpath(PAPERS_FILE).read_text(encoding="utf-8")
    try:
        table = PaperTable.model_validate(yaml.safe_load(text))
    except (yaml.YAMLError, ValidationError) as err:
        raise DataFormatError(f"{PAPERS_FILE}: {str(err).splitlines()[0]}") from err
    for name, exp in table.experiments.items():
        if exp.paper not in table.papers:
            raise DataFormatError(f"{PAPERS_FILE}: experiment {name!r} names unknown paper {exp.paper!r}")
    return table


def guess_experiment(metrics: Mapping[str, Any]) -> str | None:
    """The experiment whose rows' keys a ``metrics.json`` without an ``experiment`` key holds
    most of (runs written before that key existed); None when it holds none of any."""
    best, best_share = None, 0.0
    for name, exp in paper_table().experiments.items():
        share = sum(row.key in metrics for row in exp.rows) / len(exp.rows)
        if share > best_share:
            best, best_share = name, share
    return best


__all__ = ["PAPERS_FILE", "Paper", "Goal", "Row", "Experiment", "PaperTable", "paper_table", "guess_experiment"]
