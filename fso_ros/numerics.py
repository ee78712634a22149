"""Small numpy-only numerical helpers (no scipy: the cached design path must not import it)."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Abscissae per bracket and round of :func:`refine_maxima` (each round shrinks a bracket 16-fold).
REFINE_POINTS = 33


def refine_maxima(f: Callable[[FloatArray], FloatArray], lo: FloatArray, hi: FloatArray, xatol: float,
                  points: int = REFINE_POINTS, max_rounds: int = 200, rtol: float = 0.0) -> FloatArray:
    """Largest value of ``f`` found in each bracket ``[lo[i], hi[i]]`` by a vectorised zoom.

    Every round evaluates ``points`` equally spaced abscissae of every bracket in *one* call of ``f``
    (``f`` maps a 1-D array of abscissae to a 1-D array of values) and narrows each bracket to the
    two grid cells around its best point, until the brackets are narrower than ``xatol``. Like a
    bounded scalar search it finds a local maximum of each bracket; unlike one it costs one
    vectorised call per round (about 9 rounds from a bracket of 1e-3 to 1e-13).

    Parameters
    ----------
    f : callable
        Vectorised objective.
    lo, hi : array_like
        Bracket ends (``lo <= hi``), one bracket per entry.
    xatol : float
        Absolute width at which a bracket stops shrinking (> 0).
    rtol : float
        Also stop once two consecutive rounds raised no bracket's best value by more than
        ``rtol`` times its size (the value has converged; 0: only ``xatol`` stops).

    Returns
    -------
    numpy.ndarray
        The best value seen in each bracket (including its ends).
    """
    lo = np.array(lo, dtype=float, ndmin=1)
    hi = np.array(hi, dtype=float, ndmin=1)
    if lo.shape != hi.shape or np.any(hi < lo):
        raise ValueError("refine_maxima needs brackets lo <= hi of one shape")
    if not (xatol > 0.0 and math.isfinite(xatol)):
        raise ValueError(f"xatol = {xatol!r} must be a positive finite number")
    best = np.full(lo.shape, -np.inf)
    fractions = np.linspace(0.0, 1.0, points)
    rows = np.arange(lo.size)
    settled = 0
    for _ in range(max_rounds):
        width = hi - lo
        xs = lo[:, None] + width[:, None] * fractions[None, :]
        values = np.asarray(f(xs.ravel()), dtype=float).reshape(xs.shape)
        index = np.argmax(values, axis=1)
        previous = best
        best = np.maximum(best, values[rows, index])
        if np.all(width <= xatol):
            break
        # the bracket's centre is a grid point of the next round, so ``best`` never decreases
        settled = settled + 1 if rtol > 0.0 and np.all(best - previous <= rtol * np.abs(best)) else 0
        if settled >= 2:
            break
        step = width / (points - 1)
        centre = xs[rows, index]
        lo, hi = np.maximum(centre - step, lo), np.minimum(centre + step, hi)
    return best


def chan_merge(n_a: float, mean_a: float, m2_a: float, n_b: float, mean_b: float,
               m2_b: float) -> tuple[float, float]:
    r"""Mean and :math:`M_2 = \sum (v - \bar v)^2` of two sets of values merged (Chan, Golub and LeVeque's
    parallel combination), from their counts (``n_a + n_b > 0``), means and :math:`M_2`.

    The one writing of the merge, in plain floats: :class:`fso_ros.simulation._Moments` calls it, and
    the simulator's kernel (:mod:`fso_ros.loop_kernel`) compiles it to merge each run's block.
    """
    delta = mean_b - mean_a
    total = n_a + n_b
    return mean_a + delta * n_b / total, m2_a + (m2_b + delta * delta * n_a * n_b / total)
