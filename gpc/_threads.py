"""BLAS on one thread per process, set before numpy is imported (it reads the variables when it loads).

numpy and scipy each bring an OpenBLAS; on a small machine their idle threads spin against the loop, the
dashboard and each other, and the GP's products are too small for a second thread to gain anything.
"""

from __future__ import annotations

import os

__all__ = ["BLAS_VARIABLES", "one_blas_thread"]

BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread(force: bool = False) -> None:
    """Ask for one BLAS thread; a user's own setting is kept unless ``force`` (for worker processes)."""
    for var in BLAS_VARIABLES:
        if force:
            os.environ[var] = "1"
        else:
            os.environ.setdefault(var, "1")
