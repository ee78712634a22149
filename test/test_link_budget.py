"""Link budget h = h_a h_p (issue 15): reference numbers, closed forms against quadrature, Monte Carlo goals,
``fso link`` argument errors, ``fso analyze --turbulence``.

Sources of the reference values: Farid & Hranilovic, J. Lightwave Technol. 25(7), 2007 (pointing-loss
approximation, Meijer-G outage); the numbers v = 0.1567, A0 = 0.0307, w_eq = 2.016 mm for a = 0.25 mm,
w = 2 mm are the issue's, computed from those formulas by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import integrate, special, stats

from fso_ros import link_budget as lb
from fso_ros.cli import main
from fso_testutil import REPO

A, W = 0.25, 2.0
EXAMPLE_BAGS = (REPO / "bags" / "paper_open", REPO / "bags" / "paper_closed")


def test_farid_hranilovic_parameters_of_the_issue() -> None:
    p = lb.approx_parameters(A, W)
    assert p["v"] == pytest.approx(0.1567, abs=5e-5)
    assert p["A0"] == pytest.approx(0.0307, abs=5e-5)
    assert p["w_eq"] == pytest.approx(2.016, abs=5e-4)
    # the exact on-axis fraction 1 - exp(-2a^2/w^2) is 0.030764; the approximation is 0.07 % below it
    assert lb.Pointing(A, W, "exact").a0 == pytest.approx(-math.expm1(-2 * A * A / (W * W)), rel=1e-12)


@pytest.mark.parametrize("alpha,beta", [(4.0, 1.9), (2.0, 2.0), (11.6, 10.1), (0.7, 3.5)])
@pytest.mark.parametrize("q", [1e-8, 1e-3, 0.3, 1.0, 4.0])
def test_gamma_gamma_cdf_quadrature_equals_meijer_g(alpha: float, beta: float, q: float) -> None:
    # two independent methods: trapezoid over the outer gamma variable vs mpmath's Meijer-G
    assert lb.gamma_gamma_cdf([q], alpha, beta)[0] == pytest.approx(lb.gamma_gamma_cdf_meijer(q, alpha, beta),
                                                                    rel=1e-10)
    # the spline table used by the outage integrals
    t = lb.Turbulence.gamma_gamma(alpha, beta)
    assert t.cdf(np.array([q]))[0] == pytest.approx(lb.gamma_gamma_cdf_meijer(q, alpha, beta), rel=1e-7)


def test_rytov_formulas() -> None:
    # weak turbulence: sigma^2 -> sigma_R^2, and 1/alpha, 1/beta -> 0.49, 0.51 sigma_R^2 (Andrews & Phillips)
    r = 1e-3
    assert lb.lognormal_sigma2_from_rytov(r) == pytest.approx(r, rel=2e-3)
    a, b = lb.gamma_gamma_from_rytov(r)
    assert 1.0 / a == pytest.approx(0.49 * r, rel=2e-3)
    assert 1.0 / b == pytest.approx(0.51 * r, rel=2e-3)
    # same scintillation index in both models at any strength
    for r in (0.1, 1.0, 5.0):
        ln = lb.Turbulence.from_rytov("lognormal", r)
        gg = lb.Turbulence.from_rytov("gamma-gamma", r)
        assert ln.scintillation_index == pytest.approx(gg.scintillation_index, rel=1e-12)


@pytest.mark.parametrize("ratio", [0.5, 0.1, 0.01, 1e-3])
def test_closed_forms_equal_numerical_integration(ratio: float) -> None:
    pointing = lb.Pointing(A, W)
    a0, w_eq = pointing.a0, lb.approx_parameters(A, W)["w_eq"]
    jitter = lb.Jitter(0.0, (0.5, 0.5))
    gg = lb.Turbulence.from_rytov("gamma-gamma", 1.0)
    assert gg.alpha is not None and gg.beta is not None
    num = lb.outage_probability([ratio * a0], gg, pointing, jitter)[0]
    assert num == pytest.approx(lb.outage_gg_rayleigh_closed_form(ratio * a0, gg.alpha, gg.beta, a0, w_eq, 0.5),
                                rel=1e-8)
    ln = lb.Turbulence.lognormal(0.2)
    num = lb.outage_probability([ratio * a0], ln, pointing, jitter)[0]
    assert num == pytest.approx(lb.outage_lognormal_rayleigh_closed_form(ratio * a0, 0.2, a0, w_eq, 0.5), rel=1e-8)


def test_rician_quadrature_against_scipy_rice() -> None:
    # 2 axes, boresight, equal std: our theta-trapezoid density against scipy.stats.rice and adaptive quad
    pointing, turb = lb.Pointing(A, W), lb.Turbulence.lognormal(0.1)
    mu, s = 0.6, 0.3
    h_th = 0.02 * pointing.a0
    ours = lb.outage_probability([h_th], turb, pointing, lb.Jitter(mu, (s, s)))[0]
    rice = stats.rice(b=mu / s, scale=s)

    def integrand(r: float) -> float:
        return float(rice.pdf(r) * turb.cdf(np.array([h_th / float(pointing.h_p(np.array([r]))[0])]))[0])

    ref, _ = integrate.quad(integrand, 0.0, mu + 14 * s, epsabs=0.0, epsrel=1e-10, limit=400, points=[mu])
    assert ours == pytest.approx(ref, rel=1e-7)


def _mc(turb: lb.Turbulence, pointing: lb.Pointing, jitter: lb.Jitter, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = jitter.sample(rng, n)
    if pointing.model == "approx":
        return turb.sample(rng, n) * pointing.h_p(r)
    # exact fraction: quadrature on a grid and linear interpolation in r (the quadrature on 4e6 samples
    # would take ~20 s); the interpolation error, checked at the midpoints, is far below the test's tolerance
    grid = np.linspace(0.0, float(r.max()) + 1e-9, 20001)
    hp = pointing.h_p(grid)
    mid = 0.5 * (grid[1:] + grid[:-1])
    assert np.max(np.abs(np.interp(mid, grid, hp) / pointing.h_p(mid) - 1.0)) < 1e-5
    return turb.sample(rng, n) * np.interp(r, grid, hp)


MC_CASES = [
    # (turbulence, Rytov variance, boresight mean, stds, pointing model)
    ("lognormal", 0.3, 0.0, (0.4,), "approx"),
    ("lognormal", 0.3, 0.3, (0.4,), "approx"),
    ("lognormal", 0.3, 0.0, (0.3, 0.3), "approx"),  # Rayleigh: the closed form
    ("lognormal", 0.3, 0.3, (0.4, 0.25), "approx"),  # Beckmann
    ("gamma-gamma", 1.0, 0.0, (0.4,), "approx"),
    ("gamma-gamma", 1.0, 0.3, (0.4,), "approx"),
    ("gamma-gamma", 1.0, 0.0, (0.3, 0.3), "approx"),  # Rayleigh: Farid-Hranilovic Meijer-G
    ("gamma-gamma", 1.0, 0.3, (0.4, 0.25), "approx"),  # Beckmann
    ("gamma-gamma", 1.0, 0.0, (0.5, 0.2), "exact"),  # Hoyt, exact collected fraction
]


@pytest.mark.parametrize("case", MC_CASES, ids=lambda c: f"{c[0]}-{len(c[3])}ax-mu{c[2]}-{c[4]}")
def test_monte_carlo_counts_and_ber(case: tuple[str, float, float, tuple[float, ...], str]) -> None:
    model, rytov, mu, stds, pmodel = case
    turb = lb.Turbulence.from_rytov(model, rytov)
    pointing = lb.Pointing(A, W, pmodel)
    jitter = lb.Jitter(mu, stds)
    n = 4_000_000
    h = _mc(turb, pointing, jitter, n, seed=1500 + MC_CASES.index(case))
    for p_o in (1e-4, 1e-3):  # the BER curve is taken from the last one
        snr_grid = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0] if p_o == 1e-3 else [0.0]
        budget = lb.link_budget(turb, pointing, jitter, p_o, snr_db=snr_grid, ber_targets=())
        count = int(np.count_nonzero(h < budget.h_th))
        assert abs(count - n * p_o) <= 3.3 * math.sqrt(n * p_o), (count, n * p_o, budget.method)
        if budget.closed_form_margin_db is not None:
            assert budget.closed_form_margin_db == pytest.approx(budget.numerical_margin_db, abs=1e-6)
    snr = np.asarray(budget.snr_db)
    ber = np.asarray(budget.ber)
    checked = 0
    for s, b in zip(snr, ber):
        if b < 1e-4:
            continue
        q = special.ndtr(-math.sqrt(10 ** (s / 10) / 2) * h / pointing.a0)
        mean, se = float(q.mean()), float(q.std(ddof=1)) / math.sqrt(n)
        assert abs(b - mean) <= 3.0 * se, (s, b, mean, se)
        checked += 1
    assert checked >= 3


def test_exact_and_approximate_pointing_close_for_a_wide_beam() -> None:
    # w/a = 8: the approximation is within 0.5 % of the exact fraction for r <= w (photodetector docstring),
    # so the margins agree to a few hundredths of a dB
    turb = lb.Turbulence.from_rytov("lognormal", 0.3)
    j = lb.Jitter(0.0, (0.4,))
    m_a = lb.link_budget(turb, lb.Pointing(A, W, "approx"), j, 1e-6, snr_db=[0.0], ber_targets=()).margin_db
    m_e = lb.link_budget(turb, lb.Pointing(A, W, "exact"), j, 1e-6, snr_db=[0.0], ber_targets=()).margin_db
    assert abs(m_a - m_e) < 0.05
    assert m_a != m_e


def test_empirical_jitter_equals_sample_mean() -> None:
    rng = np.random.default_rng(3)
    y = rng.standard_normal(500) * 0.5
    turb, pointing = lb.Turbulence.from_rytov("gamma-gamma", 1.0), lb.Pointing(A, W)
    h_th = 0.05 * pointing.a0
    direct = float(np.mean(lb.gamma_gamma_cdf(h_th / pointing.h_p(y), turb.alpha or 0, turb.beta or 0)))
    assert lb.outage_probability([h_th], turb, pointing, lb.EmpiricalJitter(y))[0] == pytest.approx(direct, rel=1e-6)


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["link", "--turbulence", "gamma-gamma", "--alpha", "4", "--beta", "2", "--axes", "2",
                 "--jitter-std", "0.3", "--p-outage", "1e-4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["margin_reference"].startswith("A0")
    assert out["method"].startswith("closed form: Farid & Hranilovic")
    assert out["margin_db"] == pytest.approx(out["numerical_margin_db"], abs=1e-6)
    assert out["jitter"]["distribution"] == "Rayleigh"
    assert out["p_outage"] == 1e-4
    assert "independent" in out["independence"]


BAD = [
    (["--alpha", "0", "--beta", "2"], "--alpha"),
    (["--alpha", "2", "--beta", "-1"], "--beta"),
    (["--sigma2", "0"], "--sigma2"),
    (["--sigma2", "-0.1"], "--sigma2"),
    (["--sigma2", "0.1", "--p-outage", "0"], "--p-outage"),
    (["--sigma2", "0.1", "--p-outage", "1"], "--p-outage"),
    (["--sigma2", "0.1", "--jitter-std", "0.1,0.2"], "--jitter-std"),
    (["--sigma2", "0.1", "--axes", "2", "--jitter-std", "0.1,0.2,0.3"], "--jitter-std"),
    (["--sigma2", "0.1", "--alpha", "2", "--beta", "2"], "--sigma2"),
    (["--rytov", "1", "--alpha", "2", "--beta", "2"], "--rytov"),
    (["--turbulence", "lognormal", "--alpha", "2", "--beta", "2"], "--alpha"),
    (["--alpha", "2"], "--beta"),
    ([], "--sigma2"),
    (["--rytov", "0"], "--rytov"),
    (["--sigma2", "0.1", "--waist", "0"], "--waist"),
    (["--sigma2", "0.1", "--axes", "3"], "--axes"),
]


@pytest.mark.parametrize("argv,name", BAD, ids=[" ".join(a) or "none" for a, _ in BAD])
def test_cli_bad_input_exit_2_one_line(argv: list[str], name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["link", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("fso: error:") and name in err, err


@pytest.mark.skipif(not all(p.exists() for p in EXAMPLE_BAGS), reason="example bags not present")
def test_analyze_turbulence_on_example_bags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["analyze", *(str(p) for p in EXAMPLE_BAGS), "--turbulence", "both", "--rytov", "1", "--json"]
    assert main(args) == 0
    out: dict[str, Any] = json.loads(capsys.readouterr().out)
    link = out["link_budget"]
    assert set(link["models"]) == {"lognormal", "gamma-gamma"}
    for entry in link["models"].values():
        o, c = entry["loops"]["open loop"], entry["loops"]["closed loop"]
        # the closed loop's recorded error is 7 times smaller in std: less margin needed, a real gain
        assert entry["gain"]["margin_db"] == pytest.approx(o["margin_db"] - c["margin_db"])
        assert entry["gain"]["margin_db"] > 1.0
        assert o["jitter"]["kind"] == "empirical" and o["jitter"]["n"] == out["open"]["steps"]
    # the empirical outage is the mean of F_a(h_th/h_p(y_k)) over the recorded samples: check it at h_th
    from fso_ros.analysis import load_bag, resolve_topics

    data, _ = load_bag(EXAMPLE_BAGS[1])
    y = np.asarray(data.topics[resolve_topics(list(data.topics))["pointing_error"]].values)
    c = link["models"]["lognormal"]["loops"]["closed loop"]
    turb = lb.Turbulence.from_rytov("lognormal", 1.0)
    p = lb.Pointing(A, W)
    assert float(np.mean(turb.cdf(c["h_th"] / p.h_p(y)))) == pytest.approx(out["closed"]["outage"]["p_outage"],
                                                                          rel=1e-6)


def test_analyze_bad_turbulence_exit_2_before_reading(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "/nonexistent/bag", "--turbulence", "both", "--sigma2", "0.1"]) == 2
    assert "--turbulence both" in capsys.readouterr().err


def test_link_plots_are_written(tmp_path: Path) -> None:
    pointing = lb.Pointing(A, W)
    curves = [(loop, m, lb.Turbulence.from_rytov(m, 1.0), pointing, lb.Jitter(0.0, (std,)))
              for m in ("lognormal", "gamma-gamma") for loop, std in (("open", 0.8), ("closed", 0.11))]
    files = lb.write_link_plots(curves, tmp_path)
    assert [f.name for f in files] == ["link_outage.png", "link_ber.png"]
    assert all(f.stat().st_size > 10_000 for f in files)


@pytest.mark.skipif(not all(p.exists() for p in EXAMPLE_BAGS), reason="example bags not present")
def test_reproduce_row_equals_analyze_gains() -> None:
    from fso_ros.analysis import load_bag, resolve_topics
    from fso_ros.reproduce import _row

    ys = []
    for bag in EXAMPLE_BAGS:
        data, _ = load_bag(bag)
        ys.append(np.asarray(data.topics[resolve_topics(list(data.topics))["pointing_error"]].values))
    row = _row(**lb.reproduce_row(ys[0], ys[1], A, W))
    assert row["verdict"] == "not comparable"
    (weak_key, weak), (moderate_key, moderate) = row["ours"].items()
    assert "sigma_R^2 = 0.1" in weak_key and "sigma_R^2 = 1" in moderate_key
    # the same gains as fso analyze --turbulence computes them (analyze_link)
    for model, rytov, value in (("lognormal", 0.1, weak), ("gamma-gamma", 1.0, moderate)):
        link = lb.analyze_link([(model, lb.Turbulence.from_rytov(model, rytov))], lb.Pointing(A, W), ys,
                               ["open", "closed"], 1e-6, ber_targets=())
        assert value == round(link["models"][model]["gain"]["margin_db"], 3)
        assert value > 1.0  # the loop gains margin in both regimes on the example bags


@pytest.mark.parametrize("sigma2", [0.01, 0.1, 0.5])
def test_ber_without_pointing_error_equals_metrics_lognormal(sigma2: float) -> None:
    # jitter of 1e-4 mm: h_p = A0 (1 - 5e-9), so the A0-referred SNR is the mean-referred SNR of fso_ros.metrics;
    # our integration by parts against the outage CDF vs its Gauss-Hermite eq. (24) (two independent methods)
    from fso_ros import metrics

    snr = np.array([0.0, 10.0, 20.0, 30.0])
    ours = lb.ber_ook(snr, lb.Turbulence.lognormal(sigma2), lb.Pointing(A, W), lb.Jitter(0.0, (1e-4,)))
    ref = metrics.ber_ook_lognormal(snr, sigma2, n_nodes=200)
    np.testing.assert_allclose(ours, ref, rtol=1e-6)


def test_monte_carlo_cases_exercise_the_pointing_loss() -> None:
    # the Monte Carlo test above can fail: ignoring the pointing loss (h = A0 h_a) would put the outage at the
    # reported threshold outside the count's tolerance in every case
    n = 4_000_000
    for model, rytov, mu, stds, pmodel in MC_CASES:
        turb, pointing = lb.Turbulence.from_rytov(model, rytov), lb.Pointing(A, W, pmodel)
        for p_o in (1e-3, 1e-4):
            h_th = lb.threshold_for_outage(p_o, turb, pointing, lb.Jitter(mu, stds))
            without = float(turb.cdf(np.array([h_th / pointing.a0]))[0])
            assert abs(without - p_o) * n > 3.3 * math.sqrt(n * p_o), (model, mu, stds, p_o, without)


def test_binned_empirical_samples_agree_with_the_exact_sample_mean() -> None:
    rng = np.random.default_rng(7)
    y = 0.3 + 0.8 * rng.standard_normal(60_000)
    turb, pointing = lb.Turbulence.from_rytov("lognormal", 0.3), lb.Pointing(A, W)
    rho, wts = lb.EmpiricalJitter(y).radial_quadrature(1.0)
    assert rho.size <= lb.MAX_EMPIRICAL_NODES and wts.sum() == pytest.approx(1.0, abs=1e-12)
    for ratio in (0.3, 0.03, 0.003):
        h_th = ratio * pointing.a0
        direct = float(np.mean(turb.cdf(h_th / pointing.h_p(y))))
        assert lb.outage_probability([h_th], turb, pointing, lb.EmpiricalJitter(y))[0] == pytest.approx(direct,
                                                                                                     rel=1e-5)
