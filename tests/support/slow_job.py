"""A job for a test's background process (tests/execution/test_parallel.py): it writes a file after a while."""

import time
from pathlib import Path


def write_later(path: str, seconds: float) -> str:
    time.sleep(seconds)
    Path(path).write_text("done")
    return path
