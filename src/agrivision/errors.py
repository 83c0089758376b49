"""Domain exceptions.

Every error a user can cause (a bad file, a missing topic, a nonsense parameter) is an
:class:`AgrivisionError`. Messages name the file, topic or parameter and say what was
expected, so the CLI can print them as one line and exit with code 2. Errors raised while
handling a lower-level exception are chained with ``raise ... from err``.
"""

from __future__ import annotations


class AgrivisionError(Exception):
    """Base class of all agrivision errors caused by user input."""


class ConfigError(AgrivisionError):
    """A configuration file or parameter is invalid."""


class CalibrationError(AgrivisionError):
    """A camera model or calibration file is invalid."""


class DataFormatError(AgrivisionError):
    """A data file is missing, corrupt or does not have the expected layout."""


class BagError(DataFormatError):
    """A rosbag cannot be opened, read or written."""


class TopicNotFoundError(BagError):
    """A requested topic is not in a bag."""


class GeometryError(AgrivisionError):
    """A geometric input is out of its domain (NaN, wrong shape, degenerate)."""


class SyncError(AgrivisionError):
    """Timestamps cannot be associated (e.g. a query lies too far outside the data)."""


class PlanningError(AgrivisionError):
    """No path can be planned: start or goal outside the map or blocked, or no path exists."""
