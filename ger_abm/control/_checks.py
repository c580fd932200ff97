"""Input checks shared by the control layer: shapes, finiteness, domains.

Each check records a problem in a :class:`ger_abm.errors.Problems` collector instead of
raising, so that one call reports every bad field at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ger_abm.errors import Problems

FloatArray = NDArray[np.float64]


def as_float_array(
    problems: Problems, name: str, value: ArrayLike, shape: tuple[int, ...] | None = None
) -> FloatArray:
    """Convert ``value`` to a read-only float64 array, recording bad shape or non-finite data.

    Args:
        problems: the collector.
        name: the field name used in messages.
        value: anything numpy can read as numbers.
        shape: the expected shape, or None to accept any.

    Returns:
        The array (possibly of the wrong shape if a problem was recorded).
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        problems.add(name, value, "is not an array of numbers")
        return np.zeros(shape or (0,), dtype=np.float64)
    if shape is not None and arr.shape != shape:
        problems.add(f"{name}.shape", arr.shape, f"must be {shape}")
    elif not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        index = ",".join(str(int(i)) for i in bad)
        where = f"{name}[{index}]" if arr.ndim else name
        problems.add(where, float(arr[tuple(bad)]) if arr.ndim else float(arr), "must be finite")
    arr.setflags(write=False)
    return arr


def check_scalar(
    problems: Problems,
    name: str,
    value: object,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Check that ``value`` is a finite real number inside the given interval.

    Returns:
        ``value`` as a float (nan if it could not be read).
    """
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        problems.add(name, value, "is not a number")
        return float("nan")
    if not np.isfinite(x):
        problems.add(name, x, "must be finite")
        return x
    if lo is not None and (x <= lo if lo_open else x < lo):
        problems.add(name, x, f"must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and (x >= hi if hi_open else x > hi):
        problems.add(name, x, f"must be {'<' if hi_open else '<='} {hi}")
    return x


def check_efficiency(problems: Problems, name: str, value: object) -> float:
    """An efficiency lies in (0, 1]."""
    return check_scalar(problems, name, value, lo=0.0, hi=1.0, lo_open=True)
