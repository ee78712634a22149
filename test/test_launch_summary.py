"""The real-time summary's freshness figures and its timing warning (fso_ros.launch, pure parts).

Reference values are the counts typed into the reports below divided by the periods served.
"""

from __future__ import annotations

from numpy.testing import assert_allclose

from fso_ros.launch import TIMING_WARNING_ON_TIME, TIMING_WARNING_LATE, _freshness, timing_warning

REPORTS = {
    "photodetector_feedback": {"periods_served": 10000, "late_inputs": 2500, "unpaired_samples": 40},
    "hinf_controller": {"periods_served": 8000, "held_measurements": 2000},
    "transmitter_channel": {"periods_served": 10000, "steps_without_control": 100, "late_controls": 300},
}


def test_freshness_is_each_count_over_the_periods_its_node_served() -> None:
    fresh = _freshness(REPORTS)
    assert_allclose([fresh["detector_late_inputs"], fresh["detector_unpaired_samples"],
                     fresh["controller_held_measurements"], fresh["channel_steps_without_control"],
                     fresh["channel_late_controls"]],
                    [0.25, 0.004, 0.25, 0.01, 0.03], rtol=0, atol=1e-15)


def test_freshness_of_a_node_that_served_nothing_is_unknown_not_zero() -> None:
    fresh = _freshness({"photodetector_feedback": {"periods_served": 0, "late_inputs": 0}})
    assert fresh["detector_late_inputs"] is None
    assert fresh["controller_held_measurements"] is None


def _summary(on_time: float, late: float, unpaired: float = 0.0) -> dict[str, object]:
    return {"rate_hz": 1000.0, "worst_on_time_fraction": on_time,
            "freshness": {"detector_late_inputs": late, "detector_unpaired_samples": unpaired}}


def test_timing_warning_only_when_the_machine_missed_the_schedule() -> None:
    assert timing_warning(_summary(TIMING_WARNING_ON_TIME, TIMING_WARNING_LATE)) is None
    slow = timing_warning(_summary(TIMING_WARNING_ON_TIME - 0.01, 0.1))
    late = timing_warning(_summary(0.99, TIMING_WARNING_LATE + 0.01))
    assert slow is not None and "49 % of periods on time" in slow and "1000 Hz" in slow
    assert late is not None and "51 % of the detector's samples late" in late
    assert timing_warning(_summary(0.99, 0.1, TIMING_WARNING_LATE)) is None
    skipped = timing_warning(_summary(0.99, 0.1, TIMING_WARNING_LATE + 0.01))
    assert skipped is not None and "10 % of the detector's samples late, 51 % skipped" in skipped
    assert timing_warning({"worst_on_time_fraction": None, "freshness": None}) is None  # lockstep
