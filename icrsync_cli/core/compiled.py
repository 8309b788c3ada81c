"""Scalar loops compiled by numba, imported on first use.

The time-optimal planner evaluates thousands of candidate paths per plan, each a few
small loops (the timing law's stage rows and passes in :mod:`.to_timing`, the wheel
angles' path derivatives in :mod:`.to_path`). Interpreted as numpy, each of them is
a score of calls on arrays of a few hundred elements, and the calls cost more than
the arithmetic. Those loops are written once, as plain Python over scalars, and
:func:`compiled` hands back the numba-compiled function: the same IEEE operations
in the same order (no ``fastmath``; numpy's error model, so a division by zero gives
inf or NaN as numpy does). Tests run each source interpreted and compiled and
compare them bit for bit (tests/test_timing_compiled.py).

numba is imported by the first call, so that ``sm``, ``nm`` and the CLI's start-up
do not pay for it. Standard library and numba only; no I/O.
"""

from __future__ import annotations

from functools import cache

__all__ = ["compiled"]


@cache
def compiled(function):
    """``function`` compiled by numba (imported here, on the first call)."""
    import numba

    try:
        return numba.njit(cache=True, error_model="numpy")(function)
    except RuntimeError:
        # No writable cache beside the module nor in the user's cache directory (a
        # read-only install): compile in memory, once per process.
        return numba.njit(cache=False, error_model="numpy")(function)
