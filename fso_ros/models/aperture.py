r"""Receiving-aperture motion, eq. (6).

.. math:: x^l_{k+1} = a^l x^l_k + r^l w^l_k, \qquad \alpha_k = c^l x^l_k

The paper gives :math:`a^l = 1 - k_1\Delta T/\gamma_1` and
:math:`r^l = \sqrt{2 k_B T \gamma_1}`; the consistent Euler discretisation of the
overdamped Langevin equation scales the noise by :math:`\sqrt{\Delta T}/\gamma_1`
(docs/model.md Sec. 2), see :func:`coefficients_from_physics`. The scenario files use
normalised :math:`a^l, r^l` directly.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fso_ros.config import ApertureParams
from fso_ros.errors import ParameterError

FloatArray = NDArray[np.float64]


def aperture_step(x: FloatArray | float, w: FloatArray | float, params: ApertureParams) -> FloatArray:
    r"""One step of eq. (6), :math:`x^l_{k+1} = a^l x^l_k + r^l w^l_k`."""
    return params.a_l * np.asarray(x, dtype=float) + params.r_l * np.asarray(w, dtype=float)


def aperture_step_scalar(x: float, w: float, params: ApertureParams) -> float:
    r""":func:`aperture_step` for one run in plain floats (the node steps one sample at a time, where
    numpy's per-call overhead would dominate): the same two products and one sum in IEEE double, so
    the same bits."""
    return params.a_l * x + params.r_l * w


def stationary_variance(params: ApertureParams) -> float:
    r"""Stationary variance of the AR(1) aperture state, :math:`(r^l)^2 / (1 - (a^l)^2)`."""
    return params.r_l**2 / (1.0 - params.a_l**2)


def coefficients_from_physics(k1: float, gamma1: float, kB_T: float, dT: float) -> tuple[float, float]:
    r"""(a^l, r^l) from the overdamped Brownian model eq. (5).

    .. math:: a^l = 1 - \frac{k_1 \Delta T}{\gamma_1}, \qquad
              r^l = \frac{\sqrt{2 k_B T \gamma_1}\sqrt{\Delta T}}{\gamma_1}
    """
    for name, value in (("k1", k1), ("gamma1", gamma1), ("kB_T", kB_T), ("dT", dT)):
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(f"parameter '{name}' = {value!r} is invalid: expected a finite number > 0")
    return 1.0 - k1 * dT / gamma1, math.sqrt(2.0 * kB_T * gamma1) * math.sqrt(dT) / gamma1
