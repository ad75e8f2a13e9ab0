"""Reading what a machine measured: the files a campaign's trials come in.

:func:`read_measurement` is the one entry point: it reads the file a user gives to ``python -m
pipeline record`` (or :meth:`pipeline.campaign.Campaign.record`), a CSV (:mod:`.csv`) or a ROS 2
bag, its ``.mcap`` file or its directory (:mod:`.ros2`), checks everything about it and returns a
:class:`~pipeline.measurement.data.Measurement` on the trial's samples, or raises
:class:`~pipeline.errors.MeasurementError` with one line that names the file and what is wrong.
Nothing here writes anything.  A reader of another format is a module here and one branch in
:func:`read_measurement`.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import MeasurementError
from pipeline.measurement.csv import read_csv
from pipeline.measurement.data import FORMATS, Measurement, TrialShape
from pipeline.measurement.ros2 import read_bag

__all__ = ["FORMATS", "Measurement", "TrialShape", "read_measurement"]


def read_measurement(path: Path, dims: TrialShape, spec) -> Measurement:
    """The measured trial in the file at ``path`` for a campaign of ``dims``; ``spec`` is the run's
    :class:`pipeline.config.MeasurementParams` (used for bags).  Raises :class:`MeasurementError`."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise MeasurementError(f"{path}: file not found")
    if path.is_dir():
        return read_bag(path, dims, spec)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return read_csv(path, dims)
    if suffix == ".mcap":
        return read_bag(path, dims, spec)
    raise MeasurementError(
        f"{path}: not a measured trial this package reads (a .csv file, a ROS 2 bag's .mcap "
        "file or a ROS 2 bag directory)"
    )
