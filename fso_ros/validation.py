"""Input checks shared by the pure modules: clear :class:`~fso_ros.errors.ParameterError` messages
that name the argument, instead of a NaN or a traceback from deep inside numpy."""

from __future__ import annotations

import math
from typing import Any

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


def check_interval(name: str, value: float, low: float, high: float, *, low_open: bool, high_open: bool) -> float:
    """Validate a scalar against an interval and return it as a Python float."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a real number, got {value!r}") from exc
    lo_ok = x > low if low_open else x >= low
    hi_ok = x < high if high_open else x <= high
    if math.isnan(x) or not (lo_ok and hi_ok):
        interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ParameterError(f"{name} = {x!r} is outside the allowed range {interval}")
    return x


def check_p_outage(p_outage: Any) -> float:
    """A target outage probability, in the open interval (0, 0.5) (:mod:`fso_ros.metrics`, ``fso analyze``)."""
    try:
        p = float(p_outage)
    except (TypeError, ValueError):
        raise ParameterError(f"p_outage must be a number in (0, 0.5), got {p_outage!r}") from None
    if not 0.0 < p < 0.5:
        raise ParameterError(f"p_outage = {p!r} is outside the allowed range (0, 0.5)")
    return p


def check_ber_targets(ber_targets: Any) -> tuple[float, ...]:
    """BER targets: a non-empty sequence of numbers, each in the open interval (0, 0.5)."""
    try:
        targets = tuple(float(t) for t in ber_targets)
    except (TypeError, ValueError):
        raise ParameterError(f"ber_targets must be a sequence of numbers in (0, 0.5), got {ber_targets!r}") from None
    if not targets:
        raise ParameterError("ber_targets must not be empty")
    for t in targets:
        if not 0.0 < t < 0.5:
            raise ParameterError(f"ber target {t!r} is outside the allowed range (0, 0.5)")
    return targets


def ber_key(target: float) -> str:
    """Key of a BER target in result tables and JSON (``1e-3`` -> ``'0.001'``)."""
    return f"{target:.6g}"
