"""A case-study plant that kills its own process at a chosen step: crash tests of the runner.

``POILC_KILL_AT_STEP=S`` (environment) sends SIGKILL to the process on the
``S``-th call of ``step`` (counted from 1 across all designs of the run); unset,
the plant is the case-study plant, bit for bit.
"""

from __future__ import annotations

import os
import signal

from stages.simulate.plants import CaseStudyPlant


class KillingPlant(CaseStudyPlant):
    def __init__(self):
        self.at = int(os.environ.get("POILC_KILL_AT_STEP", "0"))
        self.calls = 0

    def step(self, x, u):
        self.calls += 1
        if self.calls == self.at:
            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(x, u)
