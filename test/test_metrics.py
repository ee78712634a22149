"""Tests of fso_ros.metrics: pointing statistics, outage (eqs. (22)-(23)), OOK BER (eq. (24)).

Every reference value states where it comes from: an independent numerical method
(scipy quadrature, Monte Carlo), a closed form evaluated by hand in the test, or a
tabulated constant.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy import special

import metrics_oracles as oracles

from fso_ros import metrics as M
from fso_ros.errors import ParameterError

#: The paper's variances: closed loop, open loop (Section 5.1) and the strongest chamber
#: turbulence (Fig. Turbb).
PAPER_SIGMA2 = (0.0231, 0.038, 0.0576)


# --------------------------------------------------------------------------------------
# Pointing statistics
# --------------------------------------------------------------------------------------
def test_pointing_error_stats_population_variance() -> None:
    """[1, 2, 3, 4]: mean 2.5, population variance ((1.5^2 + 0.5^2) * 2) / 4 = 1.25 (by hand)."""
    s = M.pointing_error_stats([1.0, 2.0, 3.0, 4.0])
    assert_allclose([s.mean, s.var, s.std, s.min, s.max], [2.5, 1.25, math.sqrt(1.25), 1.0, 4.0], rtol=1e-15)
    assert s.n == 4
    d = s.as_dict()
    assert set(d) == {"mean", "var", "std", "min", "max", "n"}
    json.dumps(d)


def test_pointing_error_stats_matches_numpy_ddof0() -> None:
    """Reference: numpy's var with ddof=0 on a 2-D random record (flattened)."""
    y = np.random.default_rng(7).normal(0.3, 0.2, size=(50, 40))
    s = M.pointing_error_stats(y)
    assert_allclose(s.var, np.var(y), rtol=1e-14)
    assert s.n == 2000


@pytest.mark.parametrize("bad", [[], [1.0, np.nan], [1.0, np.inf]])
def test_pointing_error_stats_rejects_bad(bad: list[float]) -> None:
    with pytest.raises(ParameterError, match="y"):
        M.pointing_error_stats(bad)


# --------------------------------------------------------------------------------------
# Outage probability and margins
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("sigma2", PAPER_SIGMA2)
def test_outage_closed_form_matches_quadrature(sigma2: float) -> None:
    """Reference: scipy.integrate.quad of the eq. (22) integral in the variable I.

    Margins from below 1 (P_o > 0.5) out to 3 (P_o ~ 4e-13 at sigma2 = 0.0231).
    Tolerance rtol 1e-8 (quad is asked for 1e-13; observed agreement ~1e-14).
    """
    margins = np.array([0.8, 1.0, 1.2, 1.5, 2.0, 2.5, 3.0])
    assert_allclose(M.outage_probability(margins, sigma2), oracles.outage_probability_quadrature(margins, sigma2), rtol=1e-8)


def test_outage_at_unit_margin_hand_value() -> None:
    """m = 1: P_o = Phi(sigma/2) (closed form by hand); sigma2=0.038 -> Phi(0.0974679...)."""
    sigma = math.sqrt(0.038)
    ref = 0.5 * math.erfc(-(sigma / 2.0) / math.sqrt(2.0))
    assert_allclose(M.outage_probability(1.0, 0.038), ref, rtol=1e-14)


def test_outage_margin_exact_hand_reference() -> None:
    r"""Exact margin for sigma2 = 0.038, P_o = 1e-6, by hand.

    m = exp(sigma^2/2 - sigma Phi^{-1}(P_o)), with Phi^{-1}(1e-6) = -4.753424308822899
    (standard normal quantile table), sigma = sqrt(0.038) = 0.19493588689617927:

        ln m = 0.019 + 0.19493588689617927 * 4.753424308822899
             = 0.019 + 0.9266129834342497 = 0.9456129834342497
        m    = exp(0.9456129834342497) = 2.574390954033226
        10 log10 m = 4.106745007215657 dB   ("paper dBm": 34.106745007215657)

    The paper quotes 34.3 "dBm" for this case; the exact value is 34.11.
    """
    m = M.outage_margin_exact(1e-6, 0.038)
    assert_allclose(m, 2.574390954033226, rtol=1e-13)
    assert_allclose(float(M.ratio_to_db(m)), 4.106745007215657, rtol=1e-12)
    assert_allclose(float(M.db_to_dbm_paper(M.ratio_to_db(m))), 34.106745007215657, rtol=1e-13)


def test_outage_margin_chernoff_hand_reference() -> None:
    r"""eq. (23) as printed for sigma2 = 0.038, P_o = 1e-6, by hand.

    -2 sigma^2 ln(2e-6) = -0.076 * (-13.122363377404328) = 0.9972996166827289
    sqrt(...) = 0.998649, + 0.019 -> ln m = 1.0176493..., m = exp(ln m).
    """
    ln_m = math.sqrt(-2.0 * 0.038 * math.log(2e-6)) + 0.019
    assert_allclose(math.log(2e-6), -13.122363377404328, rtol=1e-15)
    assert_allclose(M.outage_margin_chernoff(1e-6, 0.038), math.exp(ln_m), rtol=1e-14)


@pytest.mark.parametrize("sigma2", PAPER_SIGMA2)
def test_margin_exact_inverts_outage(sigma2: float) -> None:
    """outage_probability(outage_margin_exact(p)) == p; also checked once by quadrature."""
    ps = np.logspace(-9, np.log10(0.49), 25)
    back = np.array([float(M.outage_probability(M.outage_margin_exact(p, sigma2), sigma2)) for p in ps])
    assert_allclose(back, ps, rtol=1e-10)
    m = M.outage_margin_exact(1e-6, sigma2)
    assert_allclose(oracles.outage_probability_quadrature(m, sigma2), 1e-6, rtol=1e-8)


@settings(max_examples=60, deadline=None)
@given(
    p=st.floats(min_value=1e-12, max_value=0.49),
    sigma2=st.floats(min_value=1e-4, max_value=1.0),
)
def test_margin_exact_roundtrip_property(p: float, sigma2: float) -> None:
    m = M.outage_margin_exact(p, sigma2)
    assert m > 1.0
    assert_allclose(float(M.outage_probability(m, sigma2)), p, rtol=1e-9)


@pytest.mark.parametrize("sigma2", PAPER_SIGMA2)
def test_chernoff_margin_is_upper_bound(sigma2: float) -> None:
    """eq. (23) comes from Q(x) <= exp(-x^2/2)/2, so its margin is >= the exact one
    and its true outage is <= the target, for P_o in [1e-9, 1e-2]."""
    ps = np.logspace(-9, -2, 50)
    exact = np.array([M.outage_margin_exact(p, sigma2) for p in ps])
    cher = np.array([M.outage_margin_chernoff(p, sigma2) for p in ps])
    assert np.all(cher >= exact)
    assert np.all(M.outage_probability(cher, sigma2) <= ps)


def test_db_helpers() -> None:
    """10 log10(10) = 10, 10 log10(100) = 20; the paper's 'dBm' is dB + 30."""
    assert_allclose(M.ratio_to_db([10.0, 100.0, 1.0]), [10.0, 20.0, 0.0], atol=1e-14)
    assert_allclose(M.db_to_dbm_paper([0.0, 3.2]), [30.0, 33.2], rtol=1e-15)
    with pytest.raises(ParameterError, match="m"):
        M.ratio_to_db(0.0)


def test_lognormal_pdf_normalised_with_unit_mean() -> None:
    """eq. (1) integrates to 1 and has mean I0 (quad, rtol 1e-10)."""
    from scipy import integrate

    def pdf(i: float) -> float:
        return float(oracles.lognormal_pdf(i, 0.038, i0=2.0))

    total, _ = integrate.quad(pdf, 0.0, np.inf, epsrel=1e-13, limit=200)
    mean, _ = integrate.quad(lambda i: i * pdf(i), 0.0, np.inf, epsrel=1e-13, limit=200)
    assert_allclose([total, mean], [1.0, 2.0], rtol=1e-10)


@pytest.mark.parametrize(
    ("func", "args", "name"),
    [
        (M.outage_probability, (2.0, 0.0), "sigma2"),
        (M.outage_probability, (2.0, -0.1), "sigma2"),
        (M.outage_probability, (2.0, float("nan")), "sigma2"),
        (M.outage_probability, (float("nan"), 0.038), "margin"),
        (M.outage_probability, ([], 0.038), "margin"),
        (M.outage_probability, (-1.0, 0.038), "margin"),
        (M.outage_margin_exact, (0.0, 0.038), "p_outage"),
        (M.outage_margin_exact, (0.5, 0.038), "p_outage"),
        (M.outage_margin_exact, (float("nan"), 0.038), "p_outage"),
        (M.outage_margin_chernoff, (0.7, 0.038), "p_outage"),
        (M.outage_margin_chernoff, (1e-6, 0.0), "sigma2"),
        (M.ber_ook_lognormal, (float("nan"), 0.038), "snr_db"),
        (M.ber_ook_lognormal, ([], 0.038), "snr_db"),
        (M.ber_ook_lognormal, (10.0, -1.0), "sigma2"),
        (M.ber_ook_from_samples, (10.0, []), "irradiance_samples"),
        (M.ber_ook_from_samples, (10.0, [1.0, np.nan]), "irradiance_samples"),
        (M.ber_ook_from_samples, (10.0, [1.0, -0.5]), "irradiance_samples"),
        (M.scintillation_index, ([],), "irradiance"),
        (M.log_irradiance_variance, ([1.0, 0.0],), "irradiance"),
        (M.snr_for_ber, (0.5,), "target_ber"),
        (M.snr_for_ber, (0.0,), "target_ber"),
        (M.link_metrics, (0.0,), "sigma2"),
    ],
)
def test_bad_inputs_raise_parameter_error(func: object, args: tuple[object, ...], name: str) -> None:
    """Messages name the offending argument; ParameterError is a ValueError with exit code 2."""
    assert callable(func)
    with pytest.raises(ParameterError, match=name) as info:
        func(*args)
    assert isinstance(info.value, ValueError)
    assert info.value.exit_code == 2


def test_range_is_in_message() -> None:
    with pytest.raises(ParameterError, match=r"\(0, 0\.5\)"):
        M.outage_margin_exact(0.6, 0.038)


# --------------------------------------------------------------------------------------
# BER
# --------------------------------------------------------------------------------------
def test_ber_awgn_hand_value() -> None:
    """SNR = 0 dB: Q(sqrt(1/2)) = erfc(1/2)/2 = 0.4795001221869535/2 (erfc table)."""
    assert_allclose(M.ber_ook_awgn(0.0), 0.4795001221869535 / 2.0, rtol=1e-14)
    assert_allclose(oracles.q_function([0.0, 1.0]), [0.5, 0.15865525393145707], rtol=1e-14)


@pytest.mark.parametrize("sigma2", (0.038, 0.0576))
def test_ber_gauss_hermite_matches_monte_carlo(sigma2: float) -> None:
    """Reference: Monte Carlo over 1e6 lognormal draws (seed 20240613). Within 3 standard
    errors of the MC mean at each SNR."""
    snr = np.array([0.0, 5.0, 10.0, 15.0])
    gh = M.ber_ook_lognormal(snr, sigma2)
    mc = oracles.ber_ook_lognormal_mc(snr, sigma2, n_samples=1_000_000, rng=np.random.default_rng(20240613))
    assert mc.n_samples == 1_000_000
    assert np.all(np.abs(gh - mc.ber) <= 3.0 * mc.stderr)


@pytest.mark.parametrize("sigma2", PAPER_SIGMA2)
def test_ber_gauss_hermite_converged(sigma2: float) -> None:
    """30 vs 60 nodes agree to 1e-10 relative for SNR 0..15 dB (BER >~ 1e-4)."""
    snr = np.linspace(0.0, 15.0, 16)
    assert_allclose(M.ber_ook_lognormal(snr, sigma2, 30), M.ber_ook_lognormal(snr, sigma2, 60), rtol=1e-10)


def test_ber_tiny_sigma_recovers_awgn() -> None:
    """sigma2 -> 0: eq. (24) -> Q(sqrt(SNR/2)); the difference is O(sigma^2) (~1.3e-10 here)."""
    snr = np.array([0.0, 5.0, 10.0, 15.0])
    assert_allclose(M.ber_ook_lognormal(snr, 1e-12), M.ber_ook_awgn(snr), rtol=1e-9)


def test_ber_fading_penalty() -> None:
    """Fading costs SNR: BER(lognormal) > BER(AWGN), and increases with sigma2, at 10 dB."""
    b = [float(M.ber_ook_lognormal(10.0, s2)) for s2 in PAPER_SIGMA2]
    assert float(M.ber_ook_awgn(10.0)) < b[0] < b[1] < b[2]


def test_ber_from_samples_matches_gauss_hermite() -> None:
    """Lognormal samples (eq. (1), sigma2=0.038, 1e6 draws, seed 99) through the empirical
    route agree with the GH value within 3 standard errors of the sample mean of Q."""
    sigma2 = 0.038
    rng = np.random.default_rng(99)
    samples = 3.7 * np.exp(math.sqrt(sigma2) * rng.standard_normal(1_000_000) - sigma2 / 2.0)  # any scale
    snr = np.array([0.0, 5.0, 10.0, 15.0])
    emp = M.ber_ook_from_samples(snr, samples)
    gh = M.ber_ook_lognormal(snr, sigma2)
    h = samples / samples.mean()
    stderr = np.array([special.ndtr(-math.sqrt(10 ** (s / 10) / 2) * h).std() for s in snr]) / 1e3
    assert np.all(np.abs(emp - gh) <= 3.0 * stderr)


def test_ber_from_constant_samples_is_awgn() -> None:
    """A constant irradiance is no fading: the empirical route gives the AWGN BER."""
    snr = np.array([0.0, 10.0, 20.0])
    assert_allclose(M.ber_ook_from_samples(snr, np.full(10, 0.42)), M.ber_ook_awgn(snr), rtol=1e-13)


def test_snr_for_ber_awgn_hand_value() -> None:
    """BER 1e-3: Q^{-1}(1e-3) = 3.090232306167813 (normal table); SNR = 2 * 3.0902...^2."""
    ref = 10.0 * math.log10(2.0 * 3.090232306167813**2)
    assert_allclose(M.snr_for_ber(1e-3), ref, rtol=1e-13)


@pytest.mark.parametrize("target", (1e-1, 1e-3, 1e-6))
def test_snr_for_ber_inverts_ber(target: float) -> None:
    """ber(snr_for_ber(t)) == t for the AWGN, lognormal and empirical models (rtol 1e-9)."""
    assert_allclose(M.ber_ook_awgn(M.snr_for_ber(target)), target, rtol=1e-9)
    for s2 in PAPER_SIGMA2:
        assert_allclose(M.ber_ook_lognormal(M.snr_for_ber(target, sigma2=s2), s2), target, rtol=1e-9)
    samples = np.exp(0.2 * np.random.default_rng(3).standard_normal(20_000))
    snr = M.snr_for_ber(target, samples=samples)
    assert_allclose(M.ber_ook_from_samples(snr, samples), target, rtol=1e-9)


def test_snr_for_ber_unreachable_and_ambiguous() -> None:
    """10 % zero-irradiance samples give a BER floor of 0.05: 1e-3 cannot be reached."""
    samples = np.r_[np.ones(90), np.zeros(10)]
    with pytest.raises(ParameterError, match="unreachable"):
        M.snr_for_ber(1e-3, samples=samples)
    assert_allclose(M.ber_ook_from_samples(300.0, samples), 0.05, rtol=1e-12)
    with pytest.raises(ParameterError, match="sigma2"):
        M.snr_for_ber(1e-3, sigma2=0.038, samples=samples)


def test_the_tolerant_link_values_are_the_raising_ones_with_failures_left_out() -> None:
    """One computation serves link_metrics (raises) and the bag analysis (tolerant): where nothing fails
    they give the same numbers to the bit; an unreachable target is None with its error, the rest kept."""
    floor_samples = np.r_[np.ones(90), np.zeros(10)]  # BER floor 0.05 (test above)
    for s2 in PAPER_SIGMA2:
        strict = M.link_metrics(s2)
        tolerant = M.link_values(s2, 1e-6, (1e-1, 1e-3), lambda t, s2=s2: M.snr_for_ber(t, sigma2=s2), tolerant=True)
        assert tolerant.failures == ()
        assert tolerant.margin_exact == (strict.margin_exact_ratio, strict.margin_exact_db,
                                         strict.margin_exact_dbm_paper)
        assert tolerant.margin_chernoff == (strict.margin_chernoff_ratio, strict.margin_chernoff_db,
                                            strict.margin_chernoff_dbm_paper)
        assert tolerant.snr_db == strict.snr_db
        partial = M.link_values(s2, 1e-6, (1e-1, 1e-3), lambda t: M.snr_for_ber(t, samples=floor_samples),
                                tolerant=True)
        assert partial.margin_exact == tolerant.margin_exact and partial.snr_db[1] is None
        assert partial.snr_db[0] == M.snr_for_ber(1e-1, samples=floor_samples)
        assert len(partial.failures) == 1 and "unreachable" in str(partial.failures[0])
        with pytest.raises(ParameterError, match="unreachable"):
            M.link_values(s2, 1e-6, (1e-1, 1e-3), lambda t: M.snr_for_ber(t, samples=floor_samples))


# --------------------------------------------------------------------------------------
# Irradiance statistics
# --------------------------------------------------------------------------------------
def test_irradiance_statistics_hand_values() -> None:
    """[1, 3]: var 1, mean 2 -> SI 0.25;  [1, e^2]: ln -> [0, 2], var 1."""
    assert_allclose(M.scintillation_index([1.0, 3.0]), 0.25, rtol=1e-15)
    assert_allclose(M.log_irradiance_variance([1.0, math.e**2]), 1.0, rtol=1e-14)
    assert_allclose(oracles.sigma2_from_scintillation_index(math.expm1(0.038)), 0.038, rtol=1e-14)


def test_irradiance_statistics_of_lognormal_samples() -> None:
    """eq. (1) samples: var(ln I) ~ sigma2 and SI ~ exp(sigma2) - 1 (2e5 draws; rtol 2 %,
    the sampling error of a variance being sqrt(2/n) ~ 0.3 %)."""
    sigma2 = 0.038
    x = np.exp(math.sqrt(sigma2) * np.random.default_rng(5).standard_normal(200_000) - sigma2 / 2.0)
    assert_allclose(M.log_irradiance_variance(x), sigma2, rtol=0.02)
    assert_allclose(M.scintillation_index(x), math.expm1(sigma2), rtol=0.02)


# --------------------------------------------------------------------------------------
# Link metrics
# --------------------------------------------------------------------------------------
def test_link_metrics_consistent_and_json() -> None:
    lm = M.link_metrics(0.038)
    assert lm.p_outage == 1e-6 and lm.ber_targets == (1e-1, 1e-3)
    assert_allclose(lm.margin_exact_ratio, 2.574390954033226, rtol=1e-13)  # hand value above
    assert_allclose(lm.margin_exact_db, 10 * math.log10(lm.margin_exact_ratio), rtol=1e-14)
    assert_allclose(lm.margin_chernoff_dbm_paper, lm.margin_chernoff_db + 30.0, rtol=1e-15)
    assert lm.margin_chernoff_db >= lm.margin_exact_db
    for t, s in zip(lm.ber_targets, lm.snr_db):
        assert_allclose(M.ber_ook_lognormal(s, 0.038), t, rtol=1e-9)
    d = lm.as_dict()
    assert all(isinstance(k, str) and isinstance(v, float) for k, v in d.items())
    assert "snr_db_at_ber_0.001" in d and "snr_db_at_ber_0.1" in d
    assert json.loads(json.dumps(d)) == d


def test_compare_link_metrics_paper_variances() -> None:
    """Paper: 0.0380 -> 0.0231 is a (0.038-0.0231)/0.038 = 39.21 % variance reduction."""
    ol, cl = M.link_metrics(0.038), M.link_metrics(0.0231)
    c = oracles.compare_link_metrics(ol, cl)
    assert_allclose(c["variance_reduction_pct"], 100 * 0.0149 / 0.038, rtol=1e-12)
    assert_allclose(c["margin_gain_exact_db"], ol.margin_exact_db - cl.margin_exact_db, rtol=1e-14)
    assert_allclose(c["margin_gain_chernoff_db"], ol.margin_chernoff_db - cl.margin_chernoff_db, rtol=1e-14)
    assert c["snr_gain_db_at_ber_0.001"] > c["snr_gain_db_at_ber_0.1"] > 0.0
    json.dumps(c)
    with pytest.raises(ParameterError, match="ber_targets"):
        oracles.compare_link_metrics(ol, M.link_metrics(0.0231, ber_targets=(1e-2,)))
    with pytest.raises(ParameterError, match="p_outage"):
        oracles.compare_link_metrics(ol, M.link_metrics(0.0231, p_outage=1e-3))


def test_link_metrics_from_irradiance_route() -> None:
    """Route 2 on eq. (1) samples reproduces route 1 (sigma2=0.038) to sampling accuracy:
    fitted sigma2 within 2 %, SNRs within 0.05 dB (2e5 draws)."""
    sigma2 = 0.038
    x = np.exp(math.sqrt(sigma2) * np.random.default_rng(11).standard_normal(200_000) - sigma2 / 2.0)
    r2 = M.link_metrics_from_irradiance(x)
    r1 = M.link_metrics(sigma2)
    assert_allclose(r2.sigma2, sigma2, rtol=0.02)
    assert_allclose(r2.snr_db, r1.snr_db, atol=0.05)
