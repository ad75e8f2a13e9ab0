"""Run ``python -m pipeline ARGS`` in this process and SIGKILL it at a named point (of a record, or a run).

``python tests/support/kill_at.py POINT COUNT ARGS...``: the process kills itself (SIGKILL: no cleanup, no
``finally``) on the COUNT-th time it reaches POINT.  The package's own functions run unchanged; the
points only say when to die:

- ``rewrite``: on entering the log's one-step rewrite (before the trial's commit);
- ``write_record``: inside the rewrite, on writing the COUNT-th trial to the temporary file;
- ``replaced``: right after the temporary log was renamed over the log (the trial is in);
- ``input``: on writing the next input file (after the commit);
- ``manifest``: on writing the manifest (after the commit and the input file);
- ``tables``: on writing the analysis tables (after everything of the record itself);
- ``analysis``: when a design's analysis starts in a worker process (a fork of this one: the
  worker kills this process and goes on; COUNT is not used);
- ``end_trial``: on ending the COUNT-th trial written to any log (of a run or a resume too).
"""

from __future__ import annotations

import os
import signal
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import pipeline.analysis.tables as tables  # noqa: E402
import pipeline.execution.recording as campaign  # noqa: E402
import pipeline.store.log as log  # noqa: E402

#: the pid of this process and the analysis job, for :func:`analysis_in_a_worker`
_analysis: list = []


def analysis_in_a_worker(*args, **kwargs):
    """A design's analysis (sent to a worker by name, so at module level) that first kills this process."""
    main_pid, job = _analysis
    os.kill(main_pid, signal.SIGKILL)  # the worker itself goes on, as one would
    return job(*args, **kwargs)


def main() -> int:
    point, count, argv = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    calls = [0]

    def die_on(original, after: bool = False):
        def wrapper(*args, **kwargs):
            calls[0] += 1
            if calls[0] == count and not after:
                os.kill(os.getpid(), signal.SIGKILL)
            result = original(*args, **kwargs)
            if calls[0] == count and after:
                os.kill(os.getpid(), signal.SIGKILL)
            return result

        return wrapper

    if point == "rewrite":
        original = log.LogWriter.rewrite.__func__
        log.LogWriter.rewrite = classmethod(die_on(original))
    elif point == "write_record":
        log.LogWriter.write_record = die_on(log.LogWriter.write_record)
    elif point == "replaced":
        log.os.replace = die_on(os.replace, after=True)
    elif point == "input":
        campaign.write_campaign_input = die_on(campaign.write_campaign_input)
    elif point == "manifest":
        campaign.write_manifest = die_on(campaign.write_manifest)
    elif point == "end_trial":  # a trial's chunk about to be written (a run, a resume, a rewrite alike)
        log.LogWriter.end_trial = die_on(log.LogWriter.end_trial)
    elif point == "tables":
        tables.write_tables = die_on(tables.write_tables)
    elif point == "analysis":
        _analysis.extend([os.getpid(), tables._design_state])
        tables._design_state = analysis_in_a_worker
    else:
        raise SystemExit(f"unknown point {point!r}")
    from pipeline.cli import main as cli

    return cli(argv)


if __name__ == "__main__":
    sys.exit(main())
