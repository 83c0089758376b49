"""An HTML report of experiment runs: our figures beside the papers', goals met or missed, the
runs' figures, configuration and versions (``agrivision report``)."""

from agrivision.report.papers import Goal, Row, guess_experiment, paper_table
from agrivision.report.render import build_report, report_sections
from agrivision.report.runs import RunRecord, read_run

__all__ = ["build_report", "report_sections", "read_run", "RunRecord", "paper_table", "guess_experiment",
           "Goal", "Row"]
