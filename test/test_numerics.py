"""The numpy-only pieces of the verification: bracketed refinement, modal vs solved frequency response,
closed-form largest singular values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros import certificate
from fso_ros.numerics import refine_maxima


def test_refine_maxima_finds_known_maxima() -> None:
    # 1 - (x - 0.7)^2 (maximum 1) and a narrow Lorentzian of height 7 at 0.123456789
    lo, hi = np.array([0.0, 0.1]), np.array([1.0, 0.15])
    centre = 0.123456789

    def f(x: np.ndarray) -> np.ndarray:
        return np.maximum(1.0 - (x - 0.7) ** 2, 7.0 / (1.0 + ((x - centre) / 1e-4) ** 2))

    best = refine_maxima(f, lo, hi, xatol=1e-13)
    # a local search: in [0, 1] the first round's spacing (1/32) misses the 1e-4 wide peak and the
    # parabola's maximum is found (hinf_norm brackets its refinement with a dense grid for that reason);
    # in [0.1, 0.15] the narrow peak is resolved
    assert_allclose(best[0], 1.0, rtol=0, atol=1e-15)
    assert_allclose(best[1], 7.0, rtol=1e-12)
    only_parabola = refine_maxima(lambda x: 1.0 - (x - 0.7) ** 2, np.array([0.5]), np.array([0.9]), xatol=1e-13)
    assert_allclose(only_parabola[0], 1.0, rtol=0, atol=1e-15)
    # a maximum at the bracket's end is found exactly
    assert refine_maxima(lambda x: x, np.array([0.0]), np.array([2.0]), xatol=1e-12)[0] == 2.0
    with pytest.raises(ValueError, match="xatol"):
        refine_maxima(lambda x: x, np.array([0.0]), np.array([1.0]), xatol=0.0)


@pytest.mark.parametrize("seed", range(5))
def test_modal_and_solved_frequency_responses_agree(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(seed)
    n = 2 + seed
    A = rng.normal(size=(n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B, C = rng.normal(size=(n, 3)), rng.normal(size=(2, n))
    theta = np.linspace(0.0, math.pi, 301)
    modal = certificate.frequency_response(A, B, C)(theta)
    monkeypatch.setattr(certificate, "MODAL_CONDITION_LIMIT", 0.0)  # forces one solve per frequency
    solved = certificate.frequency_response(A, B, C)(theta)
    assert_allclose(modal, solved, rtol=1e-9, atol=1e-12 * float(np.abs(solved).max()))
    # sigma_max: the closed forms (p = 1, 2) against numpy's SVD
    for G in (solved, solved[:, :1, :], np.swapaxes(solved, 1, 2)):
        assert_allclose(certificate.largest_singular_values(G), np.linalg.svd(G, compute_uv=False)[:, 0], rtol=1e-12)
    wide = rng.normal(size=(7, 3, 4)) + 1j * rng.normal(size=(7, 3, 4))
    assert_allclose(certificate.largest_singular_values(wide), np.linalg.svd(wide, compute_uv=False)[:, 0], rtol=1e-12)


def test_hinf_norm_same_on_both_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    A = np.array([[0.99, 0.05], [-0.05, 0.99]])
    B = np.array([[1.0], [0.5]])
    C = np.array([[1.0, -0.3]])
    modal = certificate.hinf_norm(A, B, C)
    monkeypatch.setattr(certificate, "MODAL_CONDITION_LIMIT", 0.0)
    assert_allclose(certificate.hinf_norm(A, B, C), modal, rtol=1e-12)
