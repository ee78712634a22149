r"""Tests of fso_ros.synthesis: Theorem 1 (corrected, docs/model.md Sec. 4) and its independent verification.

References
----------
* H = 0, analytic optimum (derivation in ``test_h_zero_analytic_optimum``): epsilon* = |d| ||[c^p r^p, -c^l r^l]||.
* The joint convex SDP and the paper's six-block LMI with a line search over delta describe the
  same condition (docs/model.md Sec. 4), so their optima must agree.
* eq. (20) with its typos fixed (block (3,4) = E'P, multiplier blocks -delta I and -I/delta),
  assembled here from K, P = Y^-1, epsilon, delta: the S-procedure form of
  V(x+) - V(x) + y'y - eps^2 w'w < 0 for all phi with phi'phi <= x'H'Hx.
* H-infinity norms: brute force, sigma_max(G(e^{j theta})) = numpy.linalg.norm(G, 2) on 1e5
  equally spaced theta in [0, pi] (real system: |G| is symmetric in theta).
* The time-domain claim of the theorem, ||y||_2 <= eps ||w||_2 from x_0 = 0, by simulation.
"""

from __future__ import annotations

import dataclasses
import math

import cvxpy
import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros.config import load_scenario
from fso_ros.errors import SynthesisError
from fso_ros.models.plant import augmented_plant, deviation_nonlinearity
from fso_ros.synthesis import hinf_norm, solve_fixed_delta, synthesize, synthesize_line_search, verify

PAPER = load_scenario(None)
#: Scenarios besides the paper's: a wider aperture noise; and a narrower region with a faster aperture
#: (the latter failed the line search before the fix to solve_fixed_delta, see the report).
OTHERS = [{"aperture.r_l": 0.05},
          {"synthesis.region_p": 1.0, "aperture.r_l": 0.03, "aperture.a_l": 0.9}]
#: H = 0 scenarios (a linear plant) with non-trivial coefficients.
H0_SCENARIOS = [{}, {"aperture.a_l": 0.9, "link.d": 2.0},
                {"channel.a_p": 0.98, "channel.c_p": 0.5, "channel.b_p": 2.0, "aperture.c_l": 1.5}]


def brute_hinf(A: np.ndarray, B: np.ndarray, C: np.ndarray, points: int = 100_001) -> tuple[float, float]:
    """(max, argmax theta) of sigma_max(C (zI - A)^-1 B) over an even theta grid on [0, pi]."""
    theta = np.linspace(0.0, math.pi, points)
    z = np.exp(1j * theta)[:, None, None]
    n = A.shape[0]
    G = C @ np.linalg.solve(z * np.eye(n) - A, np.broadcast_to(B, (points,) + B.shape))
    gains = np.linalg.norm(G, 2, axis=(1, 2))
    best = int(np.argmax(gains))
    return float(gains[best]), float(theta[best])


def eq_proof16(plant, K: np.ndarray, P: np.ndarray, epsilon: float, delta: float) -> np.ndarray:
    A, B, E, R, C, H = plant.A, plant.B, plant.E, plant.R, plant.C, plant.H
    Acl = A - B @ K
    n, nw = A.shape[0], R.shape[1]
    Z = np.zeros
    rows = [
        [-P, Z((n, nw)), Z((n, 1)), Acl.T @ P, C.T, H.T],
        [Z((nw, n)), -epsilon**2 * np.eye(nw), Z((nw, 1)), R.T @ P, Z((nw, 1)), Z((nw, 1))],
        [Z((1, n)), Z((1, nw)), -delta * np.eye(1), E.T @ P, Z((1, 1)), Z((1, 1))],
        [P @ Acl, P @ R, P @ E, -P, Z((n, 1)), Z((n, 1))],
        [C, Z((1, nw)), Z((1, 1)), Z((1, n)), -np.eye(1), Z((1, 1))],
        [H, Z((1, nw)), Z((1, 1)), Z((1, n)), Z((1, 1)), -np.eye(1) / delta],
    ]
    return np.block(rows)


def _h0_plant(overrides: dict[str, float]):
    scenario = PAPER.with_values(**overrides)
    return scenario, augmented_plant(scenario, H=np.zeros((1, 2)))


@pytest.fixture(scope="module")
def paper_result():
    plant = augmented_plant(PAPER)
    return plant, synthesize(plant)


# ------------------------------------------------------------------------------------------------
# (1) H = 0: analytic optimum
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", H0_SCENARIOS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "paper")
def test_h_zero_analytic_optimum(overrides: dict[str, float]) -> None:
    r"""With H = 0 the plant is linear and epsilon* = |d| sqrt((c^p r^p)^2 + (c^l r^l)^2) = ||C R||.

    Lower bound: y_{k+1} = C x_{k+1} = C (A - BK) x_k + C R w_k, and x_k depends on w_0..w_{k-1}
    only, so the impulse w = e delta_0 from x_0 = 0 gives y_1 = C R e whatever K is: the first
    Markov parameter C R = d [c^p r^p, -c^l r^l] bounds the induced l2 gain from below.
    Achieved: the dead-beat K* = [a^p / b^p, -c^l a^l / (c^p b^p)] makes C (A - BK*) = 0, so
    G(z) = C R / z, whose H-infinity norm is exactly ||C R|| (A - BK* has eigenvalues 0 and a^l).
    """
    scenario, plant = _h0_plant(overrides)
    ch, ap = scenario.channel, scenario.aperture
    analytic = abs(scenario.d) * math.hypot(ch.c_p * ch.r_p, ap.c_l * ap.r_l)
    result = synthesize(plant)
    print(f"H=0 {overrides}: epsilon {result.epsilon:.9g} vs analytic {analytic:.9g} "
          f"(rel {result.epsilon / analytic - 1:.2e}), K {result.K.ravel()}")
    assert_allclose(result.epsilon, analytic, rtol=1e-4)
    assert result.epsilon >= analytic * (1 - 1e-7)          # cannot beat the lower bound
    Acl = plant.A - plant.B @ result.K
    closed = brute_hinf(Acl, plant.R, plant.C)[0]
    assert closed <= result.epsilon * (1 + 1e-6)
    assert closed >= analytic * (1 - 1e-12)                 # the lower bound holds for any K
    assert hinf_norm(Acl, plant.R, plant.C) <= result.epsilon * (1 + 1e-6)
    dead_beat = np.array([[ch.a_p / ch.b_p, -ap.c_l * ap.a_l / (ch.c_p * ch.b_p)]])
    assert_allclose(plant.C @ (plant.A - plant.B @ dead_beat), 0.0, atol=1e-15)
    assert_allclose(brute_hinf(plant.A - plant.B @ dead_beat, plant.R, plant.C)[0], analytic, rtol=1e-12)


# ------------------------------------------------------------------------------------------------
# (2) joint convex form vs the paper's six-block form with a line search over delta
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [{}, *OTHERS], ids=["paper", "r_l=0.05", "region=1,r_l=0.03,a_l=0.9"])
def test_joint_form_equals_line_search(overrides: dict[str, float]) -> None:
    plant = augmented_plant(PAPER.with_values(**overrides))
    joint = synthesize(plant)
    line = synthesize_line_search(plant)
    print(f"{overrides}: joint epsilon {joint.epsilon:.9g} K {joint.K.ravel()} delta {joint.delta:.6g}; "
          f"line search epsilon {line.epsilon:.9g} K {line.K.ravel()} delta {line.delta:.6g}; "
          f"rel {line.epsilon / joint.epsilon - 1:.2e}")
    assert_allclose(line.epsilon, joint.epsilon, rtol=1e-5)
    assert_allclose(line.K, joint.K, atol=1e-3)
    # The joint optimum is global: no fixed delta does better (up to the LMI margins, rtol 1e-5).
    for factor in (0.25, 0.5, 2.0, 4.0):
        found = solve_fixed_delta(plant, joint.delta * factor)
        if found is not None:
            assert found[0] >= joint.epsilon * (1 - 1e-5)


# ------------------------------------------------------------------------------------------------
# (3) independent verification of a synthesis
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [{}, *OTHERS], ids=["paper", "r_l=0.05", "region=1,r_l=0.03,a_l=0.9"])
def test_verification_without_the_solver(overrides: dict[str, float]) -> None:
    plant = augmented_plant(PAPER.with_values(**overrides))
    result = synthesize(plant)
    K, eps, delta = result.K, result.epsilon, result.delta
    P = np.linalg.inv(result.Y)
    assert np.all(np.linalg.eigvalsh((P + P.T) / 2) > 0)
    M = eq_proof16(plant, K, P, eps, delta)
    assert_allclose(M, M.T, atol=1e-9 * np.abs(M).max())
    max_eig = float(np.linalg.eigvalsh((M + M.T) / 2).max())
    assert max_eig < 0.0
    Acl = plant.A - plant.B @ K
    radius = float(np.abs(np.linalg.eigvals(Acl)).max())
    assert radius < 1.0
    Bz = np.hstack([plant.R / eps, plant.E / math.sqrt(delta)])
    Cz = np.vstack([plant.C, math.sqrt(delta) * plant.H])
    scaled, theta_scaled = brute_hinf(Acl, Bz, Cz)
    assert scaled <= 1.0 + 1e-6
    closed = brute_hinf(Acl, plant.R, plant.C)[0]
    # hinf_norm (grid + refinement) vs the brute-force grid: equal, and never below the grid.
    for B_, C_, reference in ((plant.R, plant.C, closed), (Bz, Cz, scaled)):
        value = hinf_norm(Acl, B_, C_)
        assert value >= reference * (1 - 1e-12)
        assert_allclose(value, reference, rtol=1e-6)
    # The package's own verification reports the same numbers.
    v = result.verification
    assert_allclose(v.lmi_max_eigenvalue, max_eig, rtol=1e-6, atol=1e-12)
    assert_allclose(v.scaled_hinf_norm, scaled, rtol=1e-6)
    assert_allclose(v.closed_loop_spectral_radius, radius, rtol=1e-12)
    assert_allclose(v.closed_loop_hinf_norm, closed, rtol=1e-6)
    print(f"{overrides}: max eig {max_eig:.3g}, scaled norm {scaled:.8f} at theta {theta_scaled:.4f}, "
          f"rho {radius:.6f}")


def test_hinf_norm_on_a_resonant_system() -> None:
    """A lightly damped pair of poles at theta = 0.3: the peak is interior and sharp."""
    r, w0 = 0.999, 0.3
    A = np.array([[2 * r * math.cos(w0), -r * r], [1.0, 0.0]])
    B = np.array([[1.0], [0.0]])
    C = np.array([[0.0, 1.0]])
    _, theta = brute_hinf(A, B, C)
    assert abs(theta - w0) < 1e-3
    # Zoom: 1e5 points within +-1e-3 rad of the coarse peak (spacing 2e-8 rad; half-width of the peak ~1e-3).
    local = np.linspace(theta - 1e-3, theta + 1e-3, 100_001)
    z = np.exp(1j * local)[:, None, None]
    G = C @ np.linalg.solve(z * np.eye(2) - A, np.broadcast_to(B, (local.size,) + B.shape))
    reference = float(np.linalg.norm(G, 2, axis=(1, 2)).max())
    assert_allclose(hinf_norm(A, B, C), reference, rtol=1e-8)


def test_verify_rejects_an_unstable_gain(paper_result) -> None:
    plant, result = paper_result
    bad = verify(plant, np.array([[-1.5, 0.0]]), result.epsilon, result.delta, result.Y)
    assert bad.closed_loop_spectral_radius > 1.0
    assert bad.scaled_hinf_norm == math.inf


# ------------------------------------------------------------------------------------------------
# (4) gain ratio by simulation
# ------------------------------------------------------------------------------------------------
def _linear_response(Acl: np.ndarray, R: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    x = np.zeros(Acl.shape[0])
    y = np.empty(w.shape[0])
    for k in range(w.shape[0]):
        y[k] = (C @ x)[0]
        x = Acl @ x + R @ w[k]
    return y


def test_simulated_gain_ratio_h_zero() -> None:
    """||y||_2 / ||w||_2 <= epsilon for finite-energy w through the linear closed loop (H = 0)."""
    _, plant = _h0_plant({})
    result = synthesize(plant)
    Acl = plant.A - plant.B @ result.K
    rng = np.random.default_rng(17)
    steps, active = 4000, 3000               # w = 0 after 3000 steps; the response decays (rho = 0.995)
    w = np.zeros((steps, 2))
    w[:active] = rng.standard_normal((active, 2))
    ratio = np.linalg.norm(_linear_response(Acl, plant.R, plant.C, w)) / np.linalg.norm(w)
    # Worst direction: w_k along (C R)' makes y_{k+1} = ||C R|| s_k (dead-beat), ratio -> epsilon.
    direction = (plant.C @ plant.R).ravel() / np.linalg.norm(plant.C @ plant.R)
    w_aligned = np.zeros((steps, 2))
    w_aligned[:active] = rng.standard_normal((active, 1)) * direction
    aligned = np.linalg.norm(_linear_response(Acl, plant.R, plant.C, w_aligned)) / np.linalg.norm(w_aligned)
    print(f"gain ratio random {ratio:.6f}, aligned {aligned:.6f}, epsilon {result.epsilon:.6f}")
    assert ratio <= result.epsilon
    assert aligned <= result.epsilon
    assert aligned >= 0.98 * result.epsilon


def test_simulated_gain_ratio_nonlinear(paper_result) -> None:
    """The theorem's claim for H != 0: from x~_0 = 0, ||y||_2 <= eps ||w||_2 along the nonlinear loop."""
    plant, result = paper_result
    params = PAPER.channel
    Acl = plant.A - plant.B @ result.K
    rng = np.random.default_rng(23)
    steps, active = 3000, 2000
    w = np.zeros((steps, 2))
    w[:active] = rng.standard_normal((active, 2))
    x = np.zeros(2)
    y = np.empty(steps)
    largest = 0.0
    for k in range(steps):
        y[k] = (plant.C @ x)[0]
        phi = float(deviation_nonlinearity(x[0], params))
        x = Acl @ x + plant.E[:, 0] * phi + plant.R @ w[k]
        largest = max(largest, abs(x[0]))
    assert largest <= plant.region.p             # the sector bound (and the theorem) applies
    ratio = np.linalg.norm(y) / np.linalg.norm(w)
    print(f"nonlinear gain ratio {ratio:.6f} <= epsilon {result.epsilon:.6f}")
    assert ratio <= result.epsilon


# ------------------------------------------------------------------------------------------------
# (5) failure paths
# ------------------------------------------------------------------------------------------------
def test_unstable_unactuated_aperture() -> None:
    plant = augmented_plant(PAPER)
    unstable = dataclasses.replace(plant, A=np.diag([plant.A[0, 0], 1.01]))
    with pytest.raises(SynthesisError) as info:
        synthesize(unstable)
    assert info.value.exit_code == 3
    assert "1.01" in str(info.value) and "aperture" in str(info.value) and "hint" in str(info.value)
    with pytest.raises(SynthesisError):
        synthesize_line_search(unstable)


@pytest.mark.parametrize("region", [3.9, 0.999 * 4.0])
def test_region_with_h_above_one_is_infeasible(region: float) -> None:
    r"""h >= 1 makes Theorem 1 infeasible, so synthesis must fail (exit code 3).

    Take w = 0, x = (x_p, 0) and the admissible phi = s h x_p (s = +-1): x+ = (alpha + s h) x_p e_1
    with alpha = a^p - b^p k_1, and V(x+) < V(x) for both signs needs |alpha| + h < 1.
    """
    plant = augmented_plant(PAPER.with_values(**{"synthesis.region_p": region}))
    assert plant.H[0, 0] >= 1.0
    with pytest.raises(SynthesisError) as info:
        synthesize(plant)
    assert info.value.exit_code == 3
    assert "region" in str(info.value) and "hint" in str(info.value)      # the cause and the remedy
    print(f"region {region}: h = {plant.H[0, 0]:.4g}: {info.value}")


def test_wide_but_feasible_region_is_verified() -> None:
    """region_p = 3.8 mm (h ~ 0.67 < 1): if the synthesis succeeds its verification must hold."""
    plant = augmented_plant(PAPER.with_values(**{"synthesis.region_p": 3.8}))
    assert plant.H[0, 0] < 1.0
    try:
        result = synthesize(plant)
    except SynthesisError as exc:                    # allowed, but must be the documented error
        assert exc.exit_code == 3
        return
    Acl = plant.A - plant.B @ result.K
    assert np.abs(np.linalg.eigvals(Acl)).max() < 1.0
    Bz = np.hstack([plant.R / result.epsilon, plant.E / math.sqrt(result.delta)])
    Cz = np.vstack([plant.C, math.sqrt(result.delta) * plant.H])
    assert brute_hinf(Acl, Bz, Cz)[0] <= 1.0 + 1e-6
    assert np.linalg.eigvalsh(eq_proof16(plant, result.K, np.linalg.inv(result.Y), result.epsilon,
                                         result.delta)).max() < 0.0


def test_unknown_solver(paper_result) -> None:
    plant, _ = paper_result
    for call in (lambda: synthesize(plant, solver="GUROBI9"), lambda: solve_fixed_delta(plant, 1.0, "GUROBI9")):
        with pytest.raises(SynthesisError, match="unknown solver 'GUROBI9'") as info:
            call()
        assert info.value.exit_code == 3


# ------------------------------------------------------------------------------------------------
# (6) other SDP solvers
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["SCS", "CVXOPT"])
def test_other_solvers_agree(paper_result, solver: str) -> None:
    if solver not in cvxpy.installed_solvers():
        pytest.skip(f"{solver} is not installed")
    plant, reference = paper_result
    other = synthesize(plant, solver=solver, verify_result=False)
    print(f"{solver}: epsilon {other.epsilon:.9g} vs CLARABEL {reference.epsilon:.9g}")
    assert other.solver == solver
    assert_allclose(other.epsilon, reference.epsilon, rtol=1e-3)


def test_results_do_not_depend_on_call_history(paper_result) -> None:
    """The cached, re-parametrised problems give the same answer after other scenarios and solvers."""
    plant, reference = paper_result
    for overrides in OTHERS:
        synthesize(augmented_plant(PAPER.with_values(**overrides)))
    if "SCS" in cvxpy.installed_solvers():
        synthesize(plant, solver="SCS", verify_result=False)
    again = synthesize(plant)
    assert_allclose(again.epsilon, reference.epsilon, rtol=1e-9)
    assert_allclose(again.K, reference.K, atol=1e-8)
