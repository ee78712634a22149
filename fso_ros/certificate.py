r"""Theorem 1 certificates checked with numpy only (no LMI solver, no scipy): :func:`verify`, :func:`check_certificate`.

A result of :mod:`fso_ros.synthesis` -- or an entry of :mod:`fso_ros.design_cache`, re-verified when a
controller starts -- is accepted only if the eq. (20) matrix assembled from
:math:`K, P = Y^{-1}, \varepsilon, \delta` is negative definite, :math:`A - BK` is Schur and the scaled
H-infinity norm :math:`\|[C; \sqrt\delta H](zI - A + BK)^{-1}[R/\varepsilon, E/\sqrt\delta]\|_\infty \le 1`
by a dense unit-circle sweep (:func:`hinf_norm`). A module of its own so that the cached start compiles
and loads only this part, not the cvxpy problems of :mod:`fso_ros.synthesis` (which re-exports these names).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fso_ros.errors import SynthesisError
from fso_ros.models.plant import AugmentedPlant
from fso_ros.numerics import refine_maxima

FloatArray = NDArray[np.float64]

#: Margin that turns the strict inequalities into ``M <= -LMI_MARGIN I`` and ``Y >= LMI_MARGIN I``.
LMI_MARGIN = 1e-7
#: Tolerance of the independent verification of the scaled H-infinity norm (<= 1 + this).
NORM_TOLERANCE = 1e-6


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


#: Largest condition number of A's eigenvector matrix for which :func:`hinf_norm` evaluates the
#: frequency response through the eigendecomposition (else: one linear solve per frequency).
MODAL_CONDITION_LIMIT = 1e6


def _modal_basis(A: FloatArray) -> tuple[Any, Any] | None:
    """``(lambda, V)`` of ``A = V diag(lambda) V^-1`` when ``V`` is well conditioned (:data:`MODAL_CONDITION_LIMIT`),
    else None."""
    with np.errstate(all="ignore"):
        lam, V = np.linalg.eig(A)
        modal = bool(np.all(np.isfinite(V))) and float(np.linalg.cond(V)) <= MODAL_CONDITION_LIMIT
    return (lam, V) if modal else None


def frequency_response(A: FloatArray, B: FloatArray, C: FloatArray, basis: Any = False) -> Any:
    r"""``theta -> C (e^{j theta} I - A)^{-1} B`` for a 1-D array of ``theta``, stacked ``(N, p, q)``.

    When ``A`` is diagonalisable with a well-conditioned eigenvector matrix
    (:data:`MODAL_CONDITION_LIMIT`), :math:`A = V \Lambda V^{-1}` gives
    :math:`G(z) = (CV)\,\mathrm{diag}(1/(z - \lambda_i))\,(V^{-1}B)`, a few array products per
    frequency grid (relative error about ``cond(V)`` times the machine epsilon); otherwise (e.g.
    the Jordan blocks at 0 of a dead-beat predictor loop) each frequency is one linear solve.
    ``basis`` is :func:`_modal_basis` of ``A`` when the caller has it (:func:`verify` evaluates two
    responses of one closed loop); the default computes it.
    """
    n = A.shape[0]
    modal = _modal_basis(A) if basis is False else basis
    if modal is not None:
        lam, V = modal
        W = np.linalg.solve(V, B.astype(complex))
        CV = C @ V
        p, q = CV.shape[0], W.shape[1]
        # G(z) = sum_i (CV)[:, i] (W)[i, :] / (z - lambda_i): row i of ``modes`` is mode i's rank-one p x q term
        modes = (CV[:, :, None] * W[None, :, :]).transpose(1, 0, 2).reshape(n, p * q)

        def modal_response(theta: FloatArray) -> NDArray[np.complex128]:
            resolvent = 1.0 / (np.exp(1j * theta)[:, None] - lam[None, :])  # (N, n)
            return np.asarray(resolvent @ modes).reshape(theta.size, p, q)  # one 2-D product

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
        row_norms = np.sum(G.real**2 + G.imag**2, axis=2)  # |g0|^2, |g1|^2 (in one pass over G)
        a, d = row_norms[:, 0], row_norms[:, 1]
        b = np.sum(g0 * np.conj(g1), axis=1)
        top = 0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b.real**2 + b.imag**2)
        return np.asarray(np.sqrt(np.maximum(top, 0.0)), dtype=np.float64)
    GGh = G @ np.conj(np.swapaxes(G, 1, 2))
    return np.asarray(np.sqrt(np.maximum(np.linalg.eigvalsh(GGh)[:, -1], 0.0)), dtype=np.float64)


@functools.lru_cache(maxsize=4)
def _frequency_grid(points: int) -> FloatArray:
    """The sweep of :func:`hinf_norm` (read-only: shared by every call)."""
    thetas = np.sort(np.concatenate([np.linspace(0.0, math.pi, points), np.geomspace(1e-7, 0.2, points // 4)]))
    thetas = thetas[np.concatenate(([True], np.diff(thetas) > 0.0))]  # np.unique without numpy.ma's import
    thetas.setflags(write=False)
    return thetas


def hinf_norm(A: FloatArray, B: FloatArray, C: FloatArray, points: int = 2048, basis: Any = False) -> float:
    r"""H-infinity norm :math:`\sup_\theta \sigma_{max}(C(e^{j\theta}I - A)^{-1}B)` of a stable discrete system.

    A dense sweep of :math:`\theta \in [0, \pi]` (real system: the spectrum is
    symmetric), linear plus geometric near :math:`\theta = 0` where lightly damped
    poles near :math:`z = 1` peak, followed by a bracketed refinement around
    the three best grid points (:func:`fso_ros.numerics.refine_maxima`). Numpy only:
    :func:`frequency_response` (``basis`` as there) and :func:`largest_singular_values`.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    response = frequency_response(A, B, C, basis)

    def gain(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return largest_singular_values(response(theta))

    thetas = _frequency_grid(points)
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
    basis = _modal_basis(Acl)  # one decomposition for both norms of the closed loop
    closed_norm = hinf_norm(Acl, R, C, basis=basis)
    finite_delta = math.isfinite(delta) and delta > 0
    if finite_delta:
        Bz = np.hstack([R / epsilon, E / math.sqrt(delta)])
        Cz = np.vstack([C, math.sqrt(delta) * H])
        scaled = hinf_norm(Acl, Bz, Cz, basis=basis)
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
