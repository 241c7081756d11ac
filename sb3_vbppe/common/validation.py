"""Argument checks shared by the mathematics and the algorithms: early, clear errors naming the argument."""

from __future__ import annotations

import math

import numpy as np


def check_real(
    name: str,
    value: object,
    low: float | None = None,
    high: float | None = None,
    low_inclusive: bool = True,
    high_inclusive: bool = True,
) -> float:
    """
    Check that ``value`` is a finite real number (not a bool) inside the given range, and return it as a float.

    :raises TypeError: if it is not a real number
    :raises ValueError: if it is not finite or out of range; the message names ``name`` and the allowed range
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    result = float(value)
    if not math.isfinite(result):
        raise ValueError(f"{name} must be finite, got {result}")
    too_low = low is not None and (result < low if low_inclusive else result <= low)
    too_high = high is not None and (result > high if high_inclusive else result >= high)
    if too_low or too_high:
        left = "-inf" if low is None else f"{low:g}"
        right = "inf" if high is None else f"{high:g}"
        interval = ("[" if low_inclusive and low is not None else "(") + f"{left}, {right}"
        interval += "]" if high_inclusive and high is not None else ")"
        raise ValueError(f"{name} must be in {interval}, got {result}")
    return result


def check_int(name: str, value: object, low: int | None = None, high: int | None = None) -> int:
    """
    Check that ``value`` is an integer (not a bool) in ``[low, high]`` and return it as an int.

    :raises TypeError: if it is not an integer
    :raises ValueError: if it is out of range; the message names ``name`` and the allowed range
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    result = int(value)
    if (low is not None and result < low) or (high is not None and result > high):
        left = "-inf" if low is None else str(low)
        right = "inf" if high is None else str(high)
        raise ValueError(f"{name} must be an integer in [{left}, {right}], got {result}")
    return result


def check_array(name: str, value: object, ndim: int, length: int | None = None) -> np.ndarray:
    """
    Check that ``value`` is a non-empty finite float64 array with ``ndim`` dimensions (and, if given, ``length``
    entries along the first axis), and return it.

    :raises ValueError: naming ``name``, on the wrong shape, an empty array, or NaN / inf
    """
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {array.shape}")
    if array.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise ValueError(f"{name} must have {length} entries along its first axis, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite; it holds NaN or inf")
    return array
