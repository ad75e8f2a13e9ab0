import os
import sys

# BLAS threads: the case study's matrices are 50 x 50, where OpenBLAS's thread
# wake-ups cost more than they save (the design stage ran 10x slower with two
# threads on the 2-core development machine) and thread counts can change the
# last bits of results.  Single-threaded unless the user chose otherwise; set
# before numpy is first imported, recorded in the manifest's "blas" entry.
if not any(v in os.environ for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"

from pipeline.cli import main  # noqa: E402

sys.exit(main())
