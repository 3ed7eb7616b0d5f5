"""numba, configured once: the threading layer is chosen before any parallel kernel runs.

The TBB layer warns on the older TBB some images ship; OpenMP or numba's own workqueue
behave the same for covplan's kernels.
"""

from __future__ import annotations

import numba

numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

njit = numba.njit
prange = numba.prange
set_num_threads = numba.set_num_threads
get_num_threads = numba.get_num_threads


def max_threads() -> int:
    """Threads numba may use in this process (NUMBA_NUM_THREADS; the cores by default)."""
    return int(numba.config.NUMBA_NUM_THREADS)
