"""Imported by a test helper process (tests/execution/test_parallel.py): an import that takes a long time."""

import time

time.sleep(60)
