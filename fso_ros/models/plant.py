r"""Augmented plant of eq. (7) in deviation coordinates, and the Lipschitz bound of its nonlinearity.

With :math:`\tilde x = (x^p - x^*, x^l)` around the operating point
:math:`x^* = (x^*_p, 0)` where the drift vanishes,

.. math::

    \tilde x_{k+1} = \mathbb{A}\tilde x_k + \mathbb{E}\,\tilde\varphi(\tilde x_k)
        + \mathbb{B}\tilde u_k + \mathbb{R} w_k, \qquad y_k = \mathbb{C}\tilde x_k,

:math:`\mathbb{A} = \mathrm{diag}(a^p, a^l)`, :math:`\mathbb{B} = [b^p; 0]`,
:math:`\mathbb{E} = [1; 0]` (the nonlinearity is scalar and acts on the channel
state only), :math:`\mathbb{R} = \mathrm{diag}(r^p, r^l)` (``w`` is 2-D; the paper
prints a column), :math:`\mathbb{C} = d\,[c^p, -c^l]` (the paper prints
``[r^p, -r^l]``), and :math:`\tilde\varphi(\tilde x) = \varphi(x^*_p + \tilde x_p)\Delta t`,
so :math:`\tilde\varphi(0) = 0`. The absolute input is
:math:`u = u^* + \tilde u`, :math:`u^* = (1 - a^p) x^*_p / b^p` (zero for the paper's
:math:`a^p = 1`).

The bound of eq. (8), :math:`\tilde\varphi^T\tilde\varphi \le \tilde x^T
\mathbb{H}^T\mathbb{H}\tilde x`, holds on the stated region
:math:`|\tilde x_p| \le \rho_p` with :math:`\mathbb{H} = [h, 0]`,
:math:`h = \sup_{0 < |\tilde x_p| \le \rho_p} |\tilde\varphi(\tilde x_p)/\tilde x_p|`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fso_ros.config import ChannelParams, Scenario
from fso_ros.errors import SynthesisError
from fso_ros.models.channel import drift_increment
from fso_ros.numerics import refine_maxima

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Region:
    """The deviation region on which H bounds the nonlinearity (half-widths, mm)."""

    p: float
    l: float

    def as_dict(self) -> dict[str, float]:
        return {"x_p_deviation_max": self.p, "x_l_max": self.l}


@dataclass(frozen=True)
class AugmentedPlant:
    """Matrices of eq. (7) (deviation coordinates) and the operating point they refer to."""

    A: FloatArray
    B: FloatArray
    E: FloatArray
    R: FloatArray
    C: FloatArray
    H: FloatArray
    region: Region
    x_star: float
    u_star: float

    def as_dict(self) -> dict[str, object]:
        return {name: getattr(self, name).tolist() for name in ("A", "B", "E", "R", "C", "H")}


def deviation_nonlinearity(x_dev: FloatArray | float, params: ChannelParams) -> FloatArray:
    r""":math:`\tilde\varphi(\tilde x_p) = \varphi(x^*_p + \tilde x_p)\Delta t` (zero at zero)."""
    return drift_increment(params.operating_point + np.asarray(x_dev, dtype=float), params)


def _ratio(x_dev: FloatArray, params: ChannelParams) -> FloatArray:
    """|phi~(x)/x| with its limit |phi~'(0)| = c / x*^2 at x = 0."""
    x_dev = np.asarray(x_dev, dtype=float)
    limit = params.drift_gain / params.operating_point**2
    safe = np.where(x_dev == 0.0, 1.0, x_dev)
    ratio = np.abs(deviation_nonlinearity(safe, params) / safe)
    return np.where(x_dev == 0.0, limit, ratio)


def lipschitz_bound(params: ChannelParams, region_p: float, grid_points: int = 4001) -> float:
    r"""The sector gain :math:`h` of eq. (8) over :math:`|\tilde x_p| \le \rho_p`.

    A dense grid locates the maximum of :math:`|\tilde\varphi(x)/x|`; a bracketed
    search refines it around the best grid point (numpy only: :func:`fso_ros.numerics.refine_maxima`).

    Raises
    ------
    SynthesisError
        If the region reaches :math:`x^p \le 0`, where the bound is infinite.
    """
    return _lipschitz_bound(params, float(region_p), int(grid_points))


@functools.lru_cache(maxsize=32)
def _lipschitz_bound(params: ChannelParams, region_p: float, grid_points: int) -> float:
    # Memoised (a warm design or a sweep rebuilds the plant of the same channel): the bound depends on
    # params only through drift_gain, log_center and operating_point, all strictly positive (the
    # scenario's validation), so equal keys mean the same bits of every input that matters.
    x_star = params.operating_point
    if not 0.0 < region_p < x_star:
        raise SynthesisError(
            f"the region |x^p - x*| <= {region_p:g} mm reaches x^p <= 0 (x* = {x_star:.6g} mm), where "
            "phi(x) = -K ln(x/I0)/(2 sigma^2 x) is unbounded, so no finite H exists; hint: choose "
            "synthesis.region_p below the operating point")
    grid = np.linspace(-region_p, region_p, grid_points)
    values = _ratio(grid, params)
    best = int(np.argmax(values))
    lo = grid[max(best - 1, 0)]
    hi = grid[min(best + 1, grid_points - 1)]
    refined = refine_maxima(lambda v: _ratio(v, params), np.array([lo]), np.array([hi]), xatol=1e-12, rtol=1e-15)
    return float(max(values[best], refined[0]))


def augmented_plant(scenario: Scenario, H: FloatArray | None = None) -> AugmentedPlant:
    """Assemble (A, B, E, R, C, H) of eq. (7) for a scenario; ``H`` may be given to override the bound."""
    ch, ap = scenario.channel, scenario.aperture
    if H is None:
        h = lipschitz_bound(ch, scenario.region_p)
        H = np.array([[h, 0.0]])
    return AugmentedPlant(
        A=np.array([[ch.a_p, 0.0], [0.0, ap.a_l]]),
        B=np.array([[ch.b_p], [0.0]]),
        E=np.array([[1.0], [0.0]]),
        R=np.array([[ch.r_p, 0.0], [0.0, ap.r_l]]),
        C=scenario.d * np.array([[ch.c_p, -ap.c_l]]),
        H=np.asarray(H, dtype=float).reshape(1, 2),
        region=Region(p=scenario.region_p, l=scenario.region_l),
        x_star=ch.operating_point,
        u_star=(1.0 - ch.a_p) * ch.operating_point / ch.b_p,
    )


def pointing_error(theta: FloatArray | float, alpha: FloatArray | float, scenario: Scenario) -> FloatArray:
    r"""Pointing error :math:`y = d(\theta - \alpha - \theta^*)` with :math:`\theta^* = c^p x^*_p`.

    The beam position is measured from its nominal (boresight) value, so
    :math:`y = \mathbb{C}\tilde x`, the performance output of the H-infinity design.
    """
    theta_star = scenario.channel.c_p * scenario.channel.operating_point
    return scenario.d * (np.asarray(theta, dtype=float) - np.asarray(alpha, dtype=float) - theta_star)


def pointing_error_scalar(theta: float, alpha: float, theta_star: float, d: float) -> float:
    r""":func:`pointing_error` of one sample in plain floats, with :math:`\theta^*` computed once by the
    caller (the photodetector node): the same operations in the same order, so the same bits."""
    return d * (theta - alpha - theta_star)


def deviation_state(theta: FloatArray | float, alpha: FloatArray | float, scenario: Scenario) -> tuple[
        FloatArray, FloatArray]:
    r"""Recover :math:`\tilde x = (\theta/c^p - x^*_p, \alpha/c^l)` from the measured positions."""
    x_p_dev = np.asarray(theta, dtype=float) / scenario.channel.c_p - scenario.channel.operating_point
    x_l = np.asarray(alpha, dtype=float) / scenario.aperture.c_l
    return x_p_dev, x_l


def state_feedback(K: FloatArray, theta: FloatArray | float, alpha: FloatArray | float,
                   plant: AugmentedPlant, scenario: Scenario) -> FloatArray:
    r"""Control input :math:`u = u^* - \mathbb{K}\tilde x` from measured positions."""
    x_p_dev, x_l = deviation_state(theta, alpha, scenario)
    K = np.asarray(K, dtype=float).reshape(2)
    return plant.u_star - (K[0] * x_p_dev + K[1] * x_l)


def inside_region(x_p_dev: FloatArray, x_l: FloatArray, region: Region) -> NDArray[np.bool_]:
    """Whether each deviation state lies in the region where H holds."""
    return (np.abs(x_p_dev) <= region.p) & (np.abs(x_l) <= region.l)


def check_stabilisable(plant: AugmentedPlant) -> None:
    """PBH test: every mode with |lambda| >= 1 must be controllable through B.

    Raises
    ------
    SynthesisError
        Naming the uncontrollable unstable eigenvalue.
    """
    eigenvalues = np.linalg.eigvals(plant.A)
    for lam in eigenvalues:
        if abs(lam) >= 1.0 - 1e-12:
            pbh = np.hstack([plant.A - lam * np.eye(plant.A.shape[0]), plant.B])
            if np.linalg.matrix_rank(pbh, tol=1e-9) < plant.A.shape[0]:
                raise SynthesisError(
                    f"the plant has the mode lambda = {lam.real:.6g} with |lambda| >= 1 that B cannot reach "
                    "(the aperture motion is not actuated), so no state feedback stabilises A - BK and the LMI "
                    "is infeasible; hint: the aperture model needs |aperture.a_l| < 1")


def state_order(latency_steps: int) -> list[str]:
    """Names of the entries of the delay-augmented state :math:`z_k` (see :func:`delay_augmented`)."""
    L = latency_steps
    return [f"x_p_dev[k-{L}]" if L else "x_p_dev[k]", f"x_l[k-{L}]" if L else "x_l[k]"] + [
        f"u_dev[k-{L - j}]" for j in range(L)]


def delay_augmented(plant: AugmentedPlant, latency_steps: int) -> AugmentedPlant:
    r"""The plant seen by a controller whose measurements are ``L`` samples old.

    With :math:`z_k = (\tilde x_{k-L}, \tilde u_{k-L}, \dots, \tilde u_{k-1})` (``2 + L`` states),

    .. math::

        z_{k+1} = \mathbb{A}_z z_k + \mathbb{B}_z \tilde u_k + \mathbb{R}_z w_{k-L}
            + \mathbb{E}_z \tilde\varphi, \qquad
        \mathbb{A}_z = \begin{bmatrix} \mathbb{A} & \mathbb{B} & 0 & \cdots \\
            0 & 0 & 1 & \\ & & \ddots & 1 \\ 0 & & & 0 \end{bmatrix},\quad
        \mathbb{B}_z = \begin{bmatrix} 0 \\ \vdots \\ 0 \\ 1 \end{bmatrix},

    :math:`\mathbb{R}_z = [\mathbb{R}; 0]`, :math:`\mathbb{E}_z = [\mathbb{E}; 0]` (the sector
    nonlinearity acts on the :math:`\tilde x` block), :math:`\mathbb{H}_z = [\mathbb{H}, 0]` and the
    performance output :math:`\mathbb{C}_z = [\mathbb{C}, 0]` (the pointing error ``L`` samples
    ago: same stationary variance, same :math:`H_\infty` norm). ``L = 0`` returns ``plant`` itself.
    The control is :math:`\tilde u_k = -\mathbb{K} z_k`.
    """
    L = int(latency_steps)
    if L < 0:
        raise ValueError(f"latency_steps = {L} must be >= 0")
    if L == 0:
        return plant
    n, m = plant.A.shape[0], plant.B.shape[1]
    if m != 1:
        raise ValueError("the delay augmentation is written for one control input")
    size = n + L
    A = np.zeros((size, size))
    A[:n, :n] = plant.A
    A[:n, n:n + 1] = plant.B
    for i in range(n, size - 1):
        A[i, i + 1] = 1.0
    B = np.zeros((size, 1))
    B[-1, 0] = 1.0

    def pad_rows(M: FloatArray) -> FloatArray:
        return np.vstack([M, np.zeros((L, M.shape[1]))])

    def pad_cols(M: FloatArray) -> FloatArray:
        return np.hstack([M, np.zeros((M.shape[0], L))])

    return AugmentedPlant(A=A, B=B, E=pad_rows(plant.E), R=pad_rows(plant.R), C=pad_cols(plant.C),
                          H=pad_cols(plant.H), region=plant.region, x_star=plant.x_star, u_star=plant.u_star)
