r"""Physical ranges of the graph's signals, derived from the scenario: what an input beyond them means.

A node rejects an input outside its range exactly like a NaN (counted, logged once per burst, the last
valid value held), so that a corrupted or hostile sample (e.g. ``1e308`` on a feedback topic) cannot
reach the control law or the channel's implicit solve.

* Channel state :math:`x^p`: the stationary law of :math:`\ln(x^p/I_0)` is
  :math:`N(\mu, \sigma^2)` (:func:`fso_ros.models.channel.stationary_log_moments`), so
  :math:`x^p \in [I_0 e^{\mu - n\sigma}, I_0 e^{\mu + n\sigma}]` with ``n`` = :data:`SIGMAS`, widened
  to contain the operating point :math:`x^*` with the same factor; beam position
  :math:`\theta = c^p x^p`.
* Aperture state :math:`x^l`: stationary standard deviation
  :math:`\sigma_l = r^l/\sqrt{1 - (a^l)^2}`, so :math:`|x^l| \le n\sigma_l`;
  :math:`\alpha = c^l x^l`.
* Control: one step cannot move the beam further than its whole range,
  :math:`|u - u^*| \le (x^p_{max} - x^p_{min}) / |b^p|`.

At ``n = 10`` a standard normal exceeds the bound with probability 1.5e-23 per sample: a valid run of
1e7 samples rejects nothing (test/models/test_bounds.py checks 1e7 simulated samples, open and closed
loop). The law of :math:`\ln x^p` is the open loop's for :math:`a^p = 1`; the closed loop keeps
:math:`x^p` nearer :math:`x^*`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fso_ros.config import Scenario
from fso_ros.models.aperture import stationary_variance
from fso_ros.models.channel import stationary_log_moments

#: Standard deviations of the stationary laws the ranges span.
SIGMAS = 10.0


@dataclass(frozen=True)
class SignalRanges:
    """Closed intervals ``(low, high)`` of the physical signals, in mm."""

    beam_position: tuple[float, float]
    aperture_position: tuple[float, float]
    control: tuple[float, float]

    def for_topic(self, key: str) -> tuple[float, float] | None:
        """The range of a topic key of the graph (``feedback_*`` relays the positions), or None."""
        if key in ("beam_position", "feedback_beam_position"):
            return self.beam_position
        if key in ("aperture_position", "feedback_aperture_position"):
            return self.aperture_position
        if key == "control":
            return self.control
        return None

    def as_dict(self) -> dict[str, list[float]]:
        return {"beam_position": list(self.beam_position), "aperture_position": list(self.aperture_position),
                "control": list(self.control)}


def _ordered(a: float, b: float) -> tuple[float, float]:
    return (a, b) if a <= b else (b, a)


def signal_ranges(scenario: Scenario, sigmas: float = SIGMAS) -> SignalRanges:
    """The ranges of the module docstring for a scenario."""
    ch, ap = scenario.channel, scenario.aperture
    mean, var = stationary_log_moments(ch)
    spread = sigmas * math.sqrt(var)
    x_low = min(ch.I0 * math.exp(mean - spread), ch.operating_point * math.exp(-spread))
    x_high = max(ch.I0 * math.exp(mean + spread), ch.operating_point * math.exp(spread))
    aperture = sigmas * math.sqrt(stationary_variance(ap))
    u_star = (1.0 - ch.a_p) * ch.operating_point / ch.b_p
    u_span = (x_high - x_low) / abs(ch.b_p)
    return SignalRanges(
        beam_position=_ordered(ch.c_p * x_low, ch.c_p * x_high),
        aperture_position=_ordered(-abs(ap.c_l) * aperture, abs(ap.c_l) * aperture),
        control=(u_star - u_span, u_star + u_span),
    )
