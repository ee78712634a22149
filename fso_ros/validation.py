"""Input checks shared by the pure modules: clear :class:`~fso_ros.errors.ParameterError` messages
that name the argument, instead of a NaN or a traceback from deep inside numpy."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fso_ros.errors import ParameterError

FloatArray = NDArray[np.float64]


def as_float_array(name: str, value: ArrayLike, *, finite: bool = True) -> FloatArray:
    """Convert ``value`` to a float array; reject empty, NaN and (unless ``finite`` is false) inf."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a real number or array of real numbers, got {value!r}") from exc
    if arr.size == 0:
        raise ParameterError(f"{name} must not be empty (got an array of shape {arr.shape})")
    if np.isnan(arr).any():
        raise ParameterError(f"{name} must not contain NaN (allowed: finite real values)")
    if finite and not np.isfinite(arr).all():
        raise ParameterError(f"{name} must be finite, got a value of {arr[~np.isfinite(arr)].flat[0]}")
    return arr
