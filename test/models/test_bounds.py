"""Physical signal ranges (fso_ros.models.bounds): the values they give, and that valid runs stay inside.

References: the stationary laws of the channel (ln(x/I0) ~ N(sigma^2, sigma^2), paper drift) and of the
aperture (std r_l / sqrt(1 - a_l^2) = 0.1001 mm for the paper scenario); 1.3e7 simulated samples, open and
closed loop, must all lie inside (issue 12: "a valid 1e7-step run rejects none").
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fso_ros.config import load_scenario
from fso_ros.models.bounds import signal_ranges
from fso_ros.simulation import simulate

PAPER = load_scenario(None)


def test_ranges_of_the_paper_scenario() -> None:
    r = signal_ranges(PAPER)
    s = math.sqrt(0.038)
    # the lower end is widened to the operating point's x* e^{-10 s} (x* = I0 for the paper drift)
    assert_allclose(r.beam_position, (4.0 * math.exp(-10 * s), 4.0 * math.exp(0.038 + 10 * s)), rtol=1e-12)
    assert_allclose(r.aperture_position, (-10 * 0.01 / math.sqrt(1 - 0.995**2), 10 * 0.01 / math.sqrt(1 - 0.995**2)),
                    rtol=1e-12)
    width = r.beam_position[1] - r.beam_position[0]
    assert_allclose(r.control, (-width, width), rtol=1e-12)  # u* = 0 for a^p = 1, b^p = 1
    assert r.for_topic("feedback_beam_position") == r.beam_position and r.for_topic("irradiance") is None


@pytest.mark.parametrize("open_loop", [True, False])
def test_ten_million_valid_samples_stay_inside(open_loop: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every recorded sample of 13 x 500 runs x 2000 steps lies inside its range.

    Sample layout: what a sample maximum can reveal is set by the number of stationary, nearly independent
    samples. The slowest state is the aperture (correlation time 1 / (1 - a_l) = 200 steps; the channel's is
    tau_c / dt = 100), and a run starts at the operating point, so its first 500 steps have not reached the
    stationary spread (variance 1 - a_l^1000 = 99.3 % of it at step 500). 13 x 500 runs x (2000 - 500) =
    9.75e6 stationary samples, more than the 10 x 100 x (10,000 - 500) = 9.5e6 of the former 10 x 100 runs x
    10,000 steps, in 6500 independent runs instead of 1000: the same power to catch a range drawn too narrow.
    One chunk of 500 runs per call (CHUNK_RUNS): the step loop's Python cost per step is shared by 5x more
    runs (measured without recording: 4.0 -> 1.2 CPU s per 1e6 open-loop samples), within MAX_RECORDED_STEPS
    = 1e6 recorded steps per call.
    """
    import fso_ros.models.photodetector as photodetector

    # the irradiance column (computed from the finished traces, never fed back, no range to check) is half
    # the cost of record=True; it is skipped here, every other column is the simulator's own
    skipped: list[int] = []

    def no_irradiance(gain: np.ndarray, r: np.ndarray, *args: object) -> np.ndarray:
        skipped.append(np.size(r))
        return np.full(np.shape(r), np.nan)

    monkeypatch.setattr(photodetector, "received_irradiance", no_irradiance)
    r = signal_ranges(PAPER)
    for seed in range(13):  # 13 x 500 runs x 2000 steps = 1.3e7 samples
        traces = simulate(PAPER, steps=2000, runs=500, seed=seed, open_loop=open_loop, record=True).traces
        assert traces is not None
        for name, (low, high) in (("beam_position", r.beam_position), ("aperture_position", r.aperture_position),
                                  ("control", r.control)):
            values = traces[name]
            assert values.shape == (2000, 500), name
            assert np.all((values >= low) & (values <= high)), (name, values.min(), values.max())
    assert skipped == [2000 * 500] * 13
