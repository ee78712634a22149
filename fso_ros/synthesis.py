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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fso_ros.certificate import LMI_MARGIN, NORM_TOLERANCE, HinfResult, Verification, check_certificate, \
    frequency_response, hinf_norm, in_frame, largest_singular_values, verify
from fso_ros.errors import SynthesisError
from fso_ros.models.plant import AugmentedPlant, check_stabilisable

__all__ = ["LMI_MARGIN", "NORM_TOLERANCE", "SOLVERS", "HinfResult", "Verification", "certify_gain", "check_certificate",
           "frequency_response", "hinf_norm", "in_frame", "largest_singular_values", "solve_fixed_delta", "synthesize",
           "synthesize_line_search", "verify"]

FloatArray = NDArray[np.float64]

SOLVERS = ("CLARABEL", "SCS", "CVXOPT")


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
        if h >= 1.0:
            # then the region is the cause: the multiplier collapses (check_certificate) or the solve degenerates
            cause += (f"; the sector bound |phi| <= {h:.4g} |x| of the region |x^p - x*| <= {plant.region.p:g} mm "
                      "is at least 1")
            hint = "hint: shrink synthesis.region_p so that H stays well below 1"
    return SynthesisError(f"H-infinity synthesis failed: solver {solver} returned status '{status}'; {cause}; "
                          f"{hint}")


def _solve_joint(plant: AugmentedPlant, solver: str) -> tuple[
        str, FloatArray | None, FloatArray | None, float, float]:
    """``(status, Y, S, t, mu)`` of the joint LMI through the parametrised cvxpy problem (:class:`_JointProblem`)."""
    key = ("joint", _shape(plant))
    if key not in _CACHE:
        _CACHE[key] = _JointProblem(*_shape(plant))
    lmi: _JointProblem = _CACHE[key]
    lmi.A.value, lmi.B.value, lmi.R.value = plant.A, plant.B, plant.R
    lmi.EEt.value = plant.E @ plant.E.T
    lmi.C.value, lmi.H.value = plant.C, plant.H
    status = _solve(lmi.problem, solver)
    if lmi.Y.value is None or lmi.S.value is None:
        return status, None, None, math.nan, math.nan
    return (status, np.asarray(lmi.Y.value), np.asarray(lmi.S.value), float(np.asarray(lmi.t.value)),
            float(np.asarray(lmi.mu.value)))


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
    try:
        status, Y, S, t, mu = _solve_joint(plant, solver)
    except SynthesisError as exc:
        h = float(np.abs(plant.H).max())
        raise SynthesisError(f"{exc} The LMI is badly conditioned (H = {h:.4g} on |x^p - x*| <= {plant.region.p:g} "
                             "mm); hint: shrink synthesis.region_p, or try --solver CVXOPT") from None
    if status != "optimal" or Y is None or S is None:
        raise _status_error(status, plant, solver)
    K = np.asarray(np.linalg.solve(Y.T, S.T).T, dtype=np.float64)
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
