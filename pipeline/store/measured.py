"""Reading a measured trial file of any kind the package reads: a CSV (:func:`pipeline.store.measurements.read_csv`)
or a ROS 2 bag, its ``.mcap`` file or its directory (:func:`pipeline.store.bags.read_bag`)."""

from __future__ import annotations

from pathlib import Path

from pipeline.errors import MeasurementError
from pipeline.store.bags import read_bag
from pipeline.store.measurements import Measurement, TrialShape, read_csv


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
