r"""H-infinity state-feedback synthesis of Theorem 1 (eq. (10)), corrected, with independent verification.

The paper's eq. (10) is mis-typed (block (3,4) must be :math:`\mathbb{E}^T`, not
:math:`\mathbb{Y}`, and the :math:`-\delta^{-1}\mathbf{I}` block makes it bilinear
in :math:`\delta`; docs/model.md Sec. 4). With :math:`t = \varepsilon^2` and
:math:`\mu = 1/\delta` the theorem's condition is the jointly convex LMI

.. math::

    \begin{bmatrix}
    -Y & 0 & (AY - BS)^T & YC^T & YH^T \\
    0 & -tI & R^T & 0 & 0 \\
    AY - BS & R & -Y + \mu E E^T & 0 & 0 \\
    CY & 0 & 0 & -I & 0 \\
    HY & 0 & 0 & 0 & -\mu I
    \end{bmatrix} \prec 0, \quad Y \succ 0, \quad K = S Y^{-1},

so minimising :math:`t` is one SDP and :math:`\varepsilon^* = \sqrt{t^*}` is the global
optimum of the theorem's condition (:func:`synthesize`). The paper's six-block
form, typos fixed, is an LMI for fixed :math:`\delta`; :func:`synthesize_line_search`
minimises it over :math:`\delta` as the cross-check.

Every result is verified without the LMI solver (:func:`verify`): the eq. (20)
matrix assembled from :math:`K, P = Y^{-1}, \varepsilon, \delta` must be negative
definite, :math:`A - BK` Schur, and the scaled H-infinity norm
:math:`\|[C; \sqrt\delta H](zI - A + BK)^{-1}[R/\varepsilon, E/\sqrt\delta]\|_\infty \le 1`
by a dense unit-circle sweep.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from fso_ros.errors import SynthesisError
from fso_ros.models.plant import AugmentedPlant, check_stabilisable
from fso_ros.numerics import refine_maxima

FloatArray = NDArray[np.float64]

#: Margin that turns the strict inequalities into ``M <= -LMI_MARGIN I`` and ``Y >= LMI_MARGIN I``.
LMI_MARGIN = 1e-7
#: Tolerance of the independent verification of the scaled H-infinity norm (<= 1 + this).
NORM_TOLERANCE = 1e-6
SOLVERS = ("CLARABEL", "SCS", "CVXOPT")


@dataclass(frozen=True)
class Verification:
    """Checks of a synthesis result made with numpy only (no LMI solver)."""

    lmi_max_eigenvalue: float
    scaled_hinf_norm: float
    closed_loop_spectral_radius: float
    closed_loop_hinf_norm: float

    def as_dict(self) -> dict[str, float]:
        return {
            "lmi_max_eigenvalue": self.lmi_max_eigenvalue,
            "scaled_hinf_norm": self.scaled_hinf_norm,
            "closed_loop_spectral_radius": self.closed_loop_spectral_radius,
            "closed_loop_hinf_norm": self.closed_loop_hinf_norm,
        }


@dataclass(frozen=True)
class HinfResult:
    """Optimal attenuation, gain and multiplier of Theorem 1, with their verification."""

    epsilon: float
    K: FloatArray
    delta: float
    Y: FloatArray
    status: str
    solver: str
    verification: Verification
    time_s: float
    #: F of the coordinates zeta = F z the certificate was verified in (None: the plant's own), and
    #: the certificate's Y there (:func:`certify_gain` whitens; the design cache re-verifies there)
    frame: FloatArray | None = None
    frame_Y: FloatArray | None = None


def in_frame(plant: AugmentedPlant, factor: FloatArray, K: FloatArray) -> tuple[AugmentedPlant, FloatArray]:
    """The plant and gain in the coordinates ``zeta = factor z`` (Theorem 1's condition is invariant)."""
    T = np.linalg.inv(factor)
    return AugmentedPlant(A=factor @ plant.A @ T, B=factor @ plant.B, E=factor @ plant.E, R=factor @ plant.R,
                          C=plant.C @ T, H=plant.H @ T, region=plant.region, x_star=plant.x_star,
                          u_star=plant.u_star), K @ T


@functools.lru_cache(maxsize=1)
def _installed_solvers() -> tuple[str, ...]:
    # cvxpy probes every solver it knows by importing it, on each call (about 4 ms warm): once per process
    import cvxpy as cp

    return tuple(cp.installed_solvers())


def _require_solver(solver: str) -> None:
    if solver not in SOLVERS:
        raise SynthesisError(f"unknown solver '{solver}'; expected one of {', '.join(SOLVERS)}")
    installed = _installed_solvers()
    if solver not in installed:
        raise SynthesisError(f"solver '{solver}' is not installed (installed: {', '.join(installed)})")


def _joint_lmi_problem(Y: Any, AYBS: Any, t: Any, mu: Any, R: Any, C: Any, H: Any, EEt: Any) -> Any:
    """min t subject to the jointly convex LMI of the module docstring, with ``AYBS`` = AY - BS (synthesis)
    or (A - BK)Y (analysis of a given K); ``M <= -LMI_MARGIN I`` and ``Y >= LMI_MARGIN I``."""
    import cvxpy as cp

    n, nw, ny, nh = Y.shape[0], R.shape[1], C.shape[0], H.shape[0]
    CY = C @ Y
    HY = H @ Y
    Z = np.zeros
    M = cp.bmat([
        [-Y, Z((n, nw)), AYBS.T, CY.T, HY.T],
        [Z((nw, n)), -t * np.eye(nw), R.T, Z((nw, ny)), Z((nw, nh))],
        [AYBS, R, -Y + mu * EEt, Z((n, ny)), Z((n, nh))],
        [CY, Z((ny, nw)), Z((ny, n)), -np.eye(ny), Z((ny, nh))],
        [HY, Z((nh, nw)), Z((nh, n)), Z((nh, ny)), -mu * np.eye(nh)],
    ])
    size = M.shape[0]
    return cp.Problem(cp.Minimize(t), [
        (M + M.T) / 2 << -LMI_MARGIN * np.eye(size),
        Y >> LMI_MARGIN * np.eye(n),
    ])


class _JointProblem:
    """The jointly convex SDP, built once per shape and re-solved with new parameter values."""

    def __init__(self, n: int, m: int, nw: int, nphi: int, ny: int, nh: int) -> None:
        import cvxpy as cp

        self.A = cp.Parameter((n, n))
        self.B = cp.Parameter((n, m))
        self.EEt = cp.Parameter((n, n), PSD=True)
        self.R = cp.Parameter((n, nw))
        self.C = cp.Parameter((ny, n))
        self.H = cp.Parameter((nh, n))
        self.Y = cp.Variable((n, n), symmetric=True)
        self.S = cp.Variable((m, n))
        self.t = cp.Variable(nonneg=True)
        self.mu = cp.Variable(nonneg=True)
        self.problem = _joint_lmi_problem(self.Y, self.A @ self.Y - self.B @ self.S, self.t, self.mu, self.R,
                                          self.C, self.H, self.EEt)


class _FixedDeltaProblem:
    """The paper's six-block eq. (10) with its typos fixed, an LMI for fixed delta."""

    def __init__(self, n: int, m: int, nw: int, nphi: int, ny: int, nh: int) -> None:
        import cvxpy as cp

        self.A = cp.Parameter((n, n))
        self.B = cp.Parameter((n, m))
        self.E = cp.Parameter((n, nphi))
        self.R = cp.Parameter((n, nw))
        self.C = cp.Parameter((ny, n))
        self.H = cp.Parameter((nh, n))
        self.delta = cp.Parameter(pos=True)
        self.inv_delta = cp.Parameter(pos=True)
        self.Y = cp.Variable((n, n), symmetric=True)
        self.S = cp.Variable((m, n))
        self.t = cp.Variable(nonneg=True)
        Y, S, t = self.Y, self.S, self.t
        AYBS = self.A @ Y - self.B @ S
        CY = self.C @ Y
        HY = self.H @ Y
        Z = np.zeros
        M = cp.bmat([
            [-Y, Z((n, nw)), Z((n, nphi)), AYBS.T, CY.T, HY.T],
            [Z((nw, n)), -t * np.eye(nw), Z((nw, nphi)), self.R.T, Z((nw, ny)), Z((nw, nh))],
            [Z((nphi, n)), Z((nphi, nw)), -self.delta * np.eye(nphi), self.E.T, Z((nphi, ny)), Z((nphi, nh))],
            [AYBS, self.R, self.E, -Y, Z((n, ny)), Z((n, nh))],
            [CY, Z((ny, nw)), Z((ny, nphi)), Z((ny, n)), -np.eye(ny), Z((ny, nh))],
            [HY, Z((nh, nw)), Z((nh, nphi)), Z((nh, n)), Z((nh, ny)), -self.inv_delta * np.eye(nh)],
        ])
        size = M.shape[0]
        self.problem = cp.Problem(cp.Minimize(t), [
            (M + M.T) / 2 << -LMI_MARGIN * np.eye(size),
            Y >> LMI_MARGIN * np.eye(n),
        ])


class _AnalysisProblem:
    r"""Theorem 1's condition for a given gain: the joint LMI with :math:`S = KY`, i.e.
    :math:`AY - BS = (A - BK)Y`, an LMI in :math:`(Y, t, \mu)` (the closed loop is a parameter)."""

    def __init__(self, n: int, m: int, nw: int, nphi: int, ny: int, nh: int) -> None:
        import cvxpy as cp

        del m
        self.Acl = cp.Parameter((n, n))
        self.EEt = cp.Parameter((n, n), PSD=True)
        self.R = cp.Parameter((n, nw))
        self.C = cp.Parameter((ny, n))
        self.H = cp.Parameter((nh, n))
        self.Y = cp.Variable((n, n), symmetric=True)
        self.t = cp.Variable(nonneg=True)
        self.mu = cp.Variable(nonneg=True)
        self.problem = _joint_lmi_problem(self.Y, self.Acl @ self.Y, self.t, self.mu, self.R, self.C, self.H,
                                          self.EEt)


_CACHE: dict[tuple[str, tuple[int, ...]], Any] = {}


def _shape(plant: AugmentedPlant) -> tuple[int, ...]:
    return (plant.A.shape[0], plant.B.shape[1], plant.R.shape[1], plant.E.shape[1], plant.C.shape[0],
            plant.H.shape[0])


def _solve(problem: Any, solver: str) -> str:
    import cvxpy as cp

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"solver {solver} failed on the LMI: {exc}") from None
    return str(problem.status)


def _status_error(status: str, plant: AugmentedPlant, solver: str) -> SynthesisError:
    h = float(np.abs(plant.H).max())
    cause = ("the LMI has no solution: the closed loop cannot be made stable with the sector bound "
             f"|phi| <= {h:.4g} |x| of the region |x^p - x*| <= {plant.region.p:g} mm")
    hint = "hint: shrink synthesis.region_p (smaller H), or check the aperture model is stable (|a_l| < 1)"
    if status in ("optimal_inaccurate", "infeasible_inaccurate", "unbounded_inaccurate"):
        cause = "the solver stopped without the requested accuracy (the problem is badly conditioned)"
        hint = "hint: rescale the scenario (I0, r_l, region) so the matrices have comparable magnitudes"
    return SynthesisError(f"H-infinity synthesis failed: solver {solver} returned status '{status}'; {cause}; "
                          f"{hint}")


def synthesize(plant: AugmentedPlant, solver: str = "CLARABEL", verify_result: bool = True) -> HinfResult:
    """Globally optimal epsilon, K and delta of Theorem 1 (joint convex form).

    Raises
    ------
    SynthesisError
        On an unstabilisable plant, a solver status other than optimal, or a
        result that fails the independent verification.
    """
    start = time.perf_counter()
    _require_solver(solver)
    check_stabilisable(plant)
    key = ("joint", _shape(plant))
    if key not in _CACHE:
        _CACHE[key] = _JointProblem(*_shape(plant))
    lmi: _JointProblem = _CACHE[key]
    lmi.A.value, lmi.B.value, lmi.R.value = plant.A, plant.B, plant.R
    lmi.EEt.value = plant.E @ plant.E.T
    lmi.C.value, lmi.H.value = plant.C, plant.H
    try:
        status = _solve(lmi.problem, solver)
    except SynthesisError as exc:
        h = float(np.abs(plant.H).max())
        raise SynthesisError(f"{exc} The LMI is badly conditioned (H = {h:.4g} on |x^p - x*| <= {plant.region.p:g} "
                             "mm); hint: shrink synthesis.region_p, or try --solver CVXOPT") from None
    if status != "optimal":
        raise _status_error(status, plant, solver)
    Y = np.asarray(lmi.Y.value)
    S = np.asarray(lmi.S.value)
    t = float(np.asarray(lmi.t.value))
    mu = float(np.asarray(lmi.mu.value))
    K = np.linalg.solve(Y.T, S.T).T
    epsilon = math.sqrt(t)
    delta = 1.0 / mu if mu > 0 else math.inf
    return _finish(plant, K, epsilon, delta, Y, status, solver, start, verify_result)


def _finish(plant: AugmentedPlant, K: FloatArray, epsilon: float, delta: float, Y: FloatArray, status: str,
            solver: str, start: float, verify_result: bool) -> HinfResult:
    verification = verify(plant, K, epsilon, delta, Y)
    if verify_result:
        check_certificate(plant, verification, epsilon, delta)
    return HinfResult(epsilon=epsilon, K=K.reshape(1, -1), delta=delta, Y=Y, status=status, solver=solver,
                      verification=verification, time_s=time.perf_counter() - start)


def check_certificate(plant: AugmentedPlant, verification: Verification, epsilon: float, delta: float) -> None:
    """Accept :func:`verify`'s figures as a Theorem 1 certificate of ``epsilon``, or raise.

    The multiplier ``1/delta`` is above its bound (when the plant has a nonlinearity), eq. (20) is
    negative definite, ``A - BK`` is Schur and the scaled H-infinity norm is at most 1 (+ NORM_TOLERANCE).

    Raises
    ------
    SynthesisError
        Naming the check that failed.
    """
    h = float(np.abs(plant.H).max())
    if h > 0.0 and not (math.isfinite(delta) and 1.0 / delta > 2.0 * LMI_MARGIN):
        raise SynthesisError(
            f"H-infinity synthesis failed: the S-procedure multiplier 1/delta collapsed to its bound, so no "
            f"certificate exists: the sector bound |phi| <= {h:.4g} |x| of the region |x^p - x*| <= "
            f"{plant.region.p:g} mm is too wide for any stabilising state feedback (epsilon would be "
            f"{epsilon:.4g}); hint: shrink synthesis.region_p so that H stays well below 1")
    if not verification.lmi_max_eigenvalue < 0.0:
        raise SynthesisError(
            f"the solver's result fails the independent check: eq. (20) assembled from K, P = Y^-1 has "
            f"eigenvalue {verification.lmi_max_eigenvalue:.3g} >= 0 (numerically marginal problem)")
    if verification.closed_loop_spectral_radius >= 1.0:
        raise SynthesisError(f"the synthesised K leaves A - BK unstable (spectral radius "
                             f"{verification.closed_loop_spectral_radius:.6g})")
    if verification.scaled_hinf_norm > 1.0 + NORM_TOLERANCE:
        raise SynthesisError(f"the scaled H-infinity norm {verification.scaled_hinf_norm:.8g} exceeds 1: the "
                             "solver's epsilon is not certified")


def certify_gain(plant: AugmentedPlant, K: FloatArray, solver: str = "CLARABEL",
                 verify_result: bool = True) -> HinfResult:
    """The smallest epsilon for which Theorem 1 certifies a *given* gain ``K`` (analysis LMI).

    The same jointly convex LMI as :func:`synthesize` with :math:`S = KY` fixed by ``K``; the
    result is verified independently exactly as a synthesised one (:func:`verify`).

    Raises
    ------
    SynthesisError
        If ``A - BK`` is not stable, the LMI has no solution for this gain, or the
        verification fails.
    """
    start = time.perf_counter()
    _require_solver(solver)
    K = np.asarray(K, dtype=float).reshape(plant.B.shape[1], plant.A.shape[0])
    Acl = plant.A - plant.B @ K
    radius = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if radius >= 1.0:
        raise SynthesisError(f"the gain K = {np.array2string(K.ravel(), precision=6)} leaves A - BK unstable "
                             f"(spectral radius {radius:.6g}): Theorem 1 cannot certify it")
    # Theorem 1's condition is invariant under a change of state coordinates z = T zeta
    # (P -> T' P T). The LMI is solved in coordinates where the closed loop's Lyapunov function
    # sum_j (Acl^j)' Acl^j is the identity; if the verification refuses that result, once more after
    # whitening those coordinates again, then with CVXOPT. The predictor gains of long latencies have
    # nilpotent, strongly non-normal shift chains on which Clarabel otherwise stops with an invalid
    # certificate (measured at L = 10: status optimal_inaccurate and an eq. (20) eigenvalue of +32
    # in the original coordinates; at L = 20 the second whitening was needed).
    from scipy.linalg import solve_discrete_lyapunov

    def lyapunov_metric(M: FloatArray, outer: FloatArray) -> FloatArray:
        # sum_j (M^j)' M^j in the coordinates zeta = outer z, pulled back to z
        X = solve_discrete_lyapunov(M.T, np.eye(M.shape[0]))
        X = outer.T @ ((X + X.T) / 2) @ outer
        return (X + X.T) / 2

    identity = np.eye(Acl.shape[0])
    key = ("analysis", _shape(plant))
    if key not in _CACHE:
        _CACHE[key] = _AnalysisProblem(*_shape(plant))
    lmi: _AnalysisProblem = _CACHE[key]
    failure: SynthesisError | None = None
    metric = lyapunov_metric(Acl, identity)
    # attempts: the solver asked for in the Lyapunov coordinates; the same once more re-whitened; CVXOPT
    attempts = [solver, solver] + (["CVXOPT"] if solver != "CVXOPT" else [])
    for attempt, attempt_solver in enumerate(attempts):
        factor: FloatArray = np.asarray(np.linalg.cholesky(metric).T, dtype=np.float64)  # zeta = factor z
        T = np.linalg.inv(factor)
        whitened, K_w = in_frame(plant, factor, K)
        if attempt == 0:
            metric = lyapunov_metric(factor @ Acl @ T, factor)  # for the next attempt, if any
        try:
            _require_solver(attempt_solver)
            lmi.Acl.value, lmi.R.value = factor @ Acl @ T, whitened.R
            lmi.EEt.value = whitened.E @ whitened.E.T
            lmi.C.value, lmi.H.value = whitened.C, whitened.H
            status = _solve(lmi.problem, attempt_solver)
            # "optimal_inaccurate" still yields a candidate certificate (Y, t, mu); it counts only if the
            # independent verification (eq. (20) assembled in numpy, the scaled H-infinity norm)
            # accepts it, so a loose solve can cost epsilon a little but never validity.
            if status not in ("optimal", "optimal_inaccurate") or lmi.Y.value is None:
                raise SynthesisError(
                    f"Theorem 1 cannot certify the gain K = {np.array2string(K.ravel(), precision=6)}: solver "
                    f"{attempt_solver} returned status '{status}' for the analysis LMI (sector bound |phi| <= "
                    f"{float(np.abs(plant.H).max()):.4g} |x| on |x^p - x*| <= {plant.region.p:g} mm); hint: "
                    "shrink synthesis.region_p, or use control.gain_source: min_epsilon")
            t = float(np.asarray(lmi.t.value))
            mu = float(np.asarray(lmi.mu.value))
            delta = 1.0 / mu if mu > 0 else math.inf
            Y_w = np.asarray(lmi.Y.value)
            Y_w = (Y_w + Y_w.T) / 2
            # Verified in the coordinates it was solved in: eq. (20) there is D' M D of the plant's
            # (D = diag(T, I, I, T, I, I)), the same condition, assembled from a well-conditioned P.
            checked = _finish(whitened, K_w, math.sqrt(t), delta, Y_w, status, attempt_solver, start,
                              verify_result)
        except SynthesisError as exc:
            failure = exc
            continue
        Y = T @ Y_w @ T.T  # the certificate's Y = P^-1 in the plant's coordinates
        return dataclasses.replace(checked, K=K.reshape(1, -1), Y=(Y + Y.T) / 2, frame=factor, frame_Y=Y_w)
    assert failure is not None
    raise SynthesisError(f"{failure} (after {len(attempts)} solves in re-scaled coordinates: "
                         f"{', '.join(attempts)})") from None


def solve_fixed_delta(plant: AugmentedPlant, delta: float, solver: str = "CLARABEL") -> tuple[float, FloatArray,
                                                                                               FloatArray] | None:
    """Minimal epsilon of the paper's six-block LMI (typos fixed) for a fixed ``delta``.

    Returns ``(epsilon, K, Y)``, or ``None`` if the LMI is infeasible for this delta.
    """
    _require_solver(solver)
    key = ("fixed", _shape(plant))
    if key not in _CACHE:
        _CACHE[key] = _FixedDeltaProblem(*_shape(plant))
    lmi: _FixedDeltaProblem = _CACHE[key]
    lmi.A.value, lmi.B.value, lmi.E.value, lmi.R.value = plant.A, plant.B, plant.E, plant.R
    lmi.C.value, lmi.H.value = plant.C, plant.H
    lmi.delta.value = delta
    lmi.inv_delta.value = 1.0 / delta
    try:
        status = _solve(lmi.problem, solver)
    except SynthesisError:
        # The solver gave up (e.g. Clarabel "InsufficientProgress" at an extreme delta of the line-search
        # grid): no certified solution for this delta, like an infeasible one.
        return None
    if status != "optimal":
        return None
    Y = np.asarray(lmi.Y.value)
    K = np.linalg.solve(Y.T, np.asarray(lmi.S.value).T).T
    return math.sqrt(float(np.asarray(lmi.t.value))), K, Y


def synthesize_line_search(plant: AugmentedPlant, solver: str = "CLARABEL", mu_bounds: tuple[float, float] = (
        1e-8, 1e4), tolerance: float = 1e-9) -> HinfResult:
    """The cross-check: the paper's fixed-delta LMI minimised over ``mu = 1/delta``.

    ``t*(mu)`` is convex in ``mu`` (a partial minimum of the joint convex
    problem), so a log-grid bracket followed by a bounded golden-section search
    finds its minimum.
    """
    from scipy.optimize import minimize_scalar

    start = time.perf_counter()
    check_stabilisable(plant)

    def cost(mu: float) -> float:
        result = solve_fixed_delta(plant, 1.0 / mu, solver)
        return math.inf if result is None else result[0] ** 2

    grid = np.geomspace(mu_bounds[0], mu_bounds[1], 25)
    costs = np.array([cost(float(mu)) for mu in grid])
    if not np.isfinite(costs).any():
        raise SynthesisError("the fixed-delta LMI is infeasible for every delta tried "
                             f"(1/delta in [{mu_bounds[0]:g}, {mu_bounds[1]:g}]); hint: shrink synthesis.region_p")
    best = int(np.argmin(costs))
    lo = grid[max(best - 1, 0)]
    hi = grid[min(best + 1, len(grid) - 1)]
    search = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": tolerance * hi})
    mu = float(search.x) if search.fun <= costs[best] else float(grid[best])
    found = solve_fixed_delta(plant, 1.0 / mu, solver)
    if found is None:
        raise SynthesisError("the fixed-delta LMI became infeasible at the line-search optimum")
    epsilon, K, Y = found
    return _finish(plant, K, epsilon, 1.0 / mu, Y, "optimal", solver, start, verify_result=True)


#: Largest condition number of A's eigenvector matrix for which :func:`hinf_norm` evaluates the
#: frequency response through the eigendecomposition (else: one linear solve per frequency).
MODAL_CONDITION_LIMIT = 1e6


def frequency_response(A: FloatArray, B: FloatArray, C: FloatArray) -> Any:
    r"""``theta -> C (e^{j theta} I - A)^{-1} B`` for a 1-D array of ``theta``, stacked ``(N, p, q)``.

    When ``A`` is diagonalisable with a well-conditioned eigenvector matrix
    (:data:`MODAL_CONDITION_LIMIT`), :math:`A = V \Lambda V^{-1}` gives
    :math:`G(z) = (CV)\,\mathrm{diag}(1/(z - \lambda_i))\,(V^{-1}B)`, a few array products per
    frequency grid (relative error about ``cond(V)`` times the machine epsilon); otherwise (e.g.
    the Jordan blocks at 0 of a dead-beat predictor loop) each frequency is one linear solve.
    """
    n = A.shape[0]
    with np.errstate(all="ignore"):
        lam, V = np.linalg.eig(A)
        modal = bool(np.all(np.isfinite(V))) and float(np.linalg.cond(V)) <= MODAL_CONDITION_LIMIT
    if modal:
        W = np.linalg.solve(V, B.astype(complex))
        CV = C @ V

        def modal_response(theta: FloatArray) -> NDArray[np.complex128]:
            resolvent = 1.0 / (np.exp(1j * theta)[:, None] - lam[None, :])  # (N, n)
            scaled = (resolvent[:, None, :] * CV[None, :, :]).reshape(-1, n)  # (N p, n): one 2-D product
            return np.asarray(scaled @ W).reshape(theta.size, CV.shape[0], W.shape[1])

        return modal_response
    eye = np.eye(n)

    def solved_response(theta: FloatArray) -> NDArray[np.complex128]:
        z = np.exp(1j * theta)[:, None, None]
        return np.asarray(C @ np.linalg.solve(z * eye - A, np.broadcast_to(B, (theta.size,) + B.shape)))

    return solved_response


def largest_singular_values(G: NDArray[np.complex128]) -> FloatArray:
    """``sigma_max`` of each matrix of a stack ``(N, p, q)`` (closed forms for min(p, q) <= 2)."""
    if G.shape[1] > G.shape[2]:
        G = np.conj(np.swapaxes(G, 1, 2))
    p = G.shape[1]
    if p == 1:
        return np.asarray(np.sqrt(np.sum(G.real**2 + G.imag**2, axis=(1, 2))), dtype=np.float64)
    if p == 2:
        # largest eigenvalue of G G^H = [[a, b], [b*, d]]: (a + d)/2 + sqrt(((a - d)/2)^2 + |b|^2)
        g0, g1 = G[:, 0, :], G[:, 1, :]
        a = np.sum(g0.real**2 + g0.imag**2, axis=1)
        d = np.sum(g1.real**2 + g1.imag**2, axis=1)
        b = np.sum(g0 * np.conj(g1), axis=1)
        top = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b.real**2 + b.imag**2)
        return np.asarray(np.sqrt(np.maximum(top, 0.0)), dtype=np.float64)
    GGh = G @ np.conj(np.swapaxes(G, 1, 2))
    return np.asarray(np.sqrt(np.maximum(np.linalg.eigvalsh(GGh)[:, -1], 0.0)), dtype=np.float64)


def hinf_norm(A: FloatArray, B: FloatArray, C: FloatArray, points: int = 2048) -> float:
    r"""H-infinity norm :math:`\sup_\theta \sigma_{max}(C(e^{j\theta}I - A)^{-1}B)` of a stable discrete system.

    A dense sweep of :math:`\theta \in [0, \pi]` (real system: the spectrum is
    symmetric), linear plus geometric near :math:`\theta = 0` where lightly damped
    poles near :math:`z = 1` peak, followed by a bracketed refinement around
    the three best grid points (:func:`fso_ros.numerics.refine_maxima`). Numpy only:
    :func:`frequency_response` and :func:`largest_singular_values`.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    response = frequency_response(A, B, C)

    def gain(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return largest_singular_values(response(theta))

    thetas = np.sort(np.concatenate([np.linspace(0.0, math.pi, points), np.geomspace(1e-7, 0.2, points // 4)]))
    thetas = thetas[np.concatenate(([True], np.diff(thetas) > 0.0))]  # np.unique without numpy.ma's import
    gains = gain(thetas)
    best = float(gains.max())
    top = np.argsort(gains)[-3:]
    lo = thetas[np.maximum(top - 1, 0)]
    hi = thetas[np.minimum(top + 1, thetas.size - 1)]
    refined = refine_maxima(gain, lo, hi, xatol=1e-13, rtol=1e-15)
    return max(best, float(refined.max()))


def verify(plant: AugmentedPlant, K: FloatArray, epsilon: float, delta: float,
           Y: FloatArray | None = None) -> Verification:
    """Independent checks of ``(K, epsilon, delta)`` with numpy only.

    ``lmi_max_eigenvalue`` is the largest eigenvalue of eq. (20) (typos fixed)
    assembled from ``K``, ``P = Y^{-1}``, ``epsilon`` and ``delta`` (nan without ``Y``).
    """
    A, B, E, R, C, H = plant.A, plant.B, plant.E, plant.R, plant.C, plant.H
    K = np.asarray(K, dtype=float).reshape(B.shape[1], A.shape[0])
    Acl = A - B @ K
    radius = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if radius >= 1.0:
        return Verification(math.nan, math.inf, radius, math.inf)
    closed_norm = hinf_norm(Acl, R, C)
    finite_delta = math.isfinite(delta) and delta > 0
    if finite_delta:
        Bz = np.hstack([R / epsilon, E / math.sqrt(delta)])
        Cz = np.vstack([C, math.sqrt(delta) * H])
        scaled = hinf_norm(Acl, Bz, Cz)
    else:
        scaled = closed_norm / epsilon if not np.any(H) else math.inf
    max_eig = math.nan
    if Y is not None and finite_delta:
        P = np.linalg.inv(Y)
        n, nw, nphi, ny, nh = A.shape[0], R.shape[1], E.shape[1], C.shape[0], H.shape[0]
        Z = np.zeros
        M = np.block([
            [-P, Z((n, nw)), Z((n, nphi)), Acl.T @ P, C.T, H.T],
            [Z((nw, n)), -epsilon**2 * np.eye(nw), Z((nw, nphi)), R.T @ P, Z((nw, ny)), Z((nw, nh))],
            [Z((nphi, n)), Z((nphi, nw)), -delta * np.eye(nphi), E.T @ P, Z((nphi, ny)), Z((nphi, nh))],
            [P @ Acl, P @ R, P @ E, -P, Z((n, ny)), Z((n, nh))],
            [C, Z((ny, nw)), Z((ny, nphi)), Z((ny, n)), -np.eye(ny), Z((ny, nh))],
            [H, Z((nh, nw)), Z((nh, nphi)), Z((nh, n)), Z((nh, ny)), -np.eye(nh) / delta],
        ])
        max_eig = float(np.linalg.eigvalsh((M + M.T) / 2).max())
    return Verification(lmi_max_eigenvalue=max_eig, scaled_hinf_norm=float(scaled),
                        closed_loop_spectral_radius=radius, closed_loop_hinf_norm=float(closed_norm))
