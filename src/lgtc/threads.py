"""How many CPU threads a process computes with: torch's and the BLAS libraries' alike.

``torch.set_num_threads`` bounds torch's own pool only. numpy and scipy bring an OpenBLAS
whose pool has one thread per core; once a large enough product has woken it (the
assignment's cost matrix ``so @ inv.T`` is one, at a few hundred agents), its threads keep
spinning between calls. Measured on a 2-core machine at N = 1000 (``benchmarks/scale.py``'s
env step): CPU time twice the wall time, one core burnt by a thread that does no work,
which a second process on the machine then lacks. ``set_threads`` bounds both
(threadpoolctl, for the pools of the libraries it finds loaded: it loads numpy's and scipy's
first, so that every later product runs within the bound).
"""

from __future__ import annotations

import torch

__all__ = ["set_threads"]


def set_threads(n: int) -> None:
    """Compute on ``n >= 1`` threads: torch's intra-op pool and every BLAS / OpenMP pool
    that numpy and scipy load (the limit holds for the rest of the process)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"threads={n!r} is invalid: accepted values are integers >= 1")
    import numpy  # noqa: F401  (their BLAS libraries must be loaded to be bounded)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(limits=n)
