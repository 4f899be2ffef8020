"""Shared pytest set-up: headless pygame, and single-threaded BLAS.

The matrices in these tests are small; multi-threaded OpenBLAS on a shared 2-core machine
oversubscribes the cores and makes small Cholesky factorisations 30× slower. The variables
must be set before numpy is first imported, which conftest.py is (pytest loads it first).
"""

import os
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
if "numpy" not in sys.modules:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
