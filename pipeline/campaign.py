"""The Python API of a campaign on a machine, for rig scripts that automate the loop.

::

    from pipeline.campaign import Campaign

    campaign = Campaign.start("data/runs/rig", overrides=["plant.n=2", "plant.l=1", "plant.m=1",
                                                          "designs=[poilc]", "trials=30"])
    # or, later, in another process: campaign = Campaign.open("data/runs/rig")
    while not campaign.complete:
        nxt = campaign.next_input()            # InputToPlay(design, trial, csv, npy, u)
        measured = run_the_machine(nxt.u)      # the rig's own code: writes a .csv or a ROS 2 bag
        result = campaign.record(measured)     # RecordResult(design, trial, rmse, next_input, ...)
        print(result.trial, result.rmse[-1])

Every method does what the command line does (``python -m pipeline run --set plant.name=external
...`` and ``python -m pipeline record``), with the same checks, locks and crash safety
(:mod:`pipeline.execution.recording`), and raises the same errors
(:class:`pipeline.errors.UserError` and its subclasses for bad input, nothing changed).
``record`` writes no tables, figures or timeline unless asked (``derive=True``); ``analyse``,
``figures``, ``view``, ``replay`` and ``check`` take the campaign directory at any time.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.execution.recording import (
    RecordResult,
    choose_design,
    next_input,
    record_and_derive,
    refuse_other_directories,
)
from pipeline.store.inputs import campaign_input
from pipeline.store.manifest import Manifest, Status, read_manifest

__all__ = ["Campaign", "InputToPlay", "RecordResult"]


@dataclass(frozen=True)
class InputToPlay:
    """The input the machine plays next: trial ``trial`` of ``design``, its files and its values ``(N, l)``."""

    design: str
    trial: int
    csv: Path
    npy: Path
    u: np.ndarray


class Campaign:
    """A campaign directory (``plant.name: external``); see the module docstring."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        refuse_other_directories(self.path)  # a missing directory, or a run that is not a campaign

    @classmethod
    def start(
        cls, out: str | Path, *, params: str | Path | None = None, overrides: Sequence[str] = (), force: bool = False
    ) -> Campaign:
        """Start a campaign in ``out`` from a parameter file (default ``./params.yaml`` when it exists,
        else the built-in defaults) and ``--set``-style ``overrides``; ``plant.name=external`` is implied."""
        from pipeline.config import load_config
        from pipeline.execution.recording import start

        config, source = load_config(params, ["plant.name=external", *overrides, f"out={json.dumps(str(out))}"])
        start(
            config,
            source,
            force=force,
            remedy="pass force=True to replace it, open it with Campaign.open to go on with it, or choose another",
        )
        return cls(out)

    @classmethod
    def open(cls, path: str | Path) -> Campaign:
        """The existing campaign at ``path`` (to go on recording where it stopped, in any process),
        first brought in line with its logs under its lock, as a record does: after a record killed
        once its trial was in, ``complete`` and ``trials_completed`` are then those of the log."""
        campaign = cls(path)
        designs = campaign.designs
        if designs:
            next_input(campaign.path, designs[0])  # repairs every design
        return campaign

    @property
    def manifest(self) -> Manifest:
        """The campaign's manifest as it is on disk now."""
        return read_manifest(self.path)

    @property
    def designs(self) -> list[str]:
        return list(self.manifest.designs)

    @property
    def trials(self) -> int:
        """Trials per design."""
        return int(self.manifest.params["trials"])

    def trials_completed(self, design: str | None = None) -> int:
        manifest = self.manifest
        return manifest.designs[choose_design(self.path, manifest, design)].trials_completed

    @property
    def complete(self) -> bool:
        """Every design has all its trials (or has failed)."""
        return all(entry.status in (Status.COMPLETE, Status.FAILED) for entry in self.manifest.designs.values())

    def next_input(self, design: str | None = None) -> InputToPlay | None:
        """The input of design ``design``'s next trial (None when its campaign is complete or it failed).

        Should the input files be missing or not match the log (a record that was interrupted), they
        are written again first (under the campaign's lock)."""
        name, k, u = next_input(self.path, design)
        if u is None:
            return None
        csv = campaign_input(self.path, name, k)
        return InputToPlay(design=name, trial=k, csv=csv, npy=csv.with_suffix(".npy"), u=u)

    def record(
        self,
        file: str | Path,
        design: str | None = None,
        *,
        derive: bool = False,
        figures: bool = True,
        view: bool = True,
        connect: str | None = None,
        on_recorded: Callable[[RecordResult], None] | None = None,
    ) -> RecordResult:
        """Record the measured trial in ``file`` (``.csv``, ``.mcap`` or a ROS 2 bag directory) as
        design ``design``'s next trial; with ``derive``, then write the tables (and the figures and
        ``run.rrd`` as asked); with ``connect``, stream the timeline to that rerun viewer.
        ``on_recorded(result)`` is called once the trial is in, before anything is derived."""
        return record_and_derive(
            self.path,
            Path(file),
            design,
            derive=derive,
            figures=figures,
            view=view,
            connect=connect,
            on_recorded=on_recorded,
        )

    def __repr__(self) -> str:
        manifest = self.manifest
        done = ", ".join(
            f"{d} {e.trials_completed}/{e.trials_requested} {e.status.value}" for d, e in manifest.designs.items()
        )
        return f"Campaign({str(self.path)!r}: {done})"
