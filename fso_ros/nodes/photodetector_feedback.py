"""``photodetector_feedback``: pointing error, received irradiance, and the emulated feedback link.

Subscribes ``fso/beam_position`` and ``fso/aperture_position``; publishes
``fso/pointing_error`` (y_k = d(theta_k - alpha_k - theta*)), ``fso/irradiance``
(turbulence fading x^p/I0 times the fraction of the Gaussian beam on the detector)
and relays (theta_k, alpha_k) over the feedback link (latency ``feedback.latency_steps``,
seeded losses ``feedback.drop_probability``) as ``fso/feedback/beam_position`` and
``fso/feedback/aperture_position``. Unless the link is ideal it also publishes
``fso/feedback/delivered``, the running count of delivered samples, after each
sample, so the controller in lockstep knows what to wait for (lockstep only).

In real time every relayed measurement also carries ``fso/feedback/sample_slot``: the slot in
which the older of its two positions was published (from the source timestamps of the beam and
aperture messages), so that the controller knows the age of what it holds. The three feedback
messages of one delivery are published together and paired by the controller by their
publication sequence numbers.
"""

from __future__ import annotations

from collections import deque
from typing import Any


from fso_ros import noise
from fso_ros.models.feedback_link import ScalarFeedbackLink
from fso_ros.models.photodetector import ScalarIrradiance
from fso_ros.models.plant import pointing_error_scalar
from fso_ros.ros.clock import RunningStats
from fso_ros.ros.node import FsoNode
from fso_ros.ros.run import run_node


class PhotodetectorFeedback(FsoNode):
    # Real time: the slot opens soon after the sources publish (phase 0) and waits, woken by each
    # arrival, for the beam and aperture samples of the sample in progress until mid-sample; what
    # has not arrived by then is held (a stale input).
    period_phase = 0.1
    input_deadline_phase = 0.55

    def __init__(self) -> None:
        super().__init__("photodetector_feedback")
        sc = self.scenario
        self.theta_star = sc.channel.c_p * sc.channel.operating_point
        self.link = ScalarFeedbackLink(sc.feedback)
        self.link_rng = noise.stream(sc.seed, noise.FEEDBACK_STREAM, self.run_index)
        self.delivered = 0
        self.y_stats = RunningStats()
        self.irradiance = ScalarIrradiance(sc.detector_radius, sc.detector_waist)
        self.k = 0
        self.thetas: deque[float] = deque()
        self.alphas: deque[float] = deque()
        self.theta_latest = self.theta_star
        self.alpha_latest = 0.0
        self.fresh_theta = self.fresh_alpha = False
        self.stale_inputs = 0
        for key in ("pointing_error", "irradiance", "feedback_beam_position", "feedback_aperture_position"):
            self.publisher(key)
        # The delivered-count clock serves lockstep only: in real time the controller sees lost
        # samples as periods without a fresh measurement.
        self.ticks = not sc.feedback.ideal and sc.mode == "lockstep"
        if self.ticks:
            self.publisher("feedback_delivered")
        self.realtime = sc.mode == "realtime"
        #: real time: the slot of the newest beam / aperture sample, and the slot tags in the link
        self.theta_slot = self.alpha_slot = 0
        self.slot_tags: deque[int] = deque()
        if self.realtime:
            self.publisher("feedback_sample_slot")
            self.subscribe("beam_position", self.on_theta_info, initial=self.theta_star, with_info=True)
            self.subscribe("aperture_position", self.on_alpha_info, initial=0.0, with_info=True)
        else:
            self.subscribe("beam_position", self.on_theta, initial=self.theta_star)
            self.subscribe("aperture_position", self.on_alpha, initial=0.0)
        self.get_logger().info(
            f"photodetector: radius {sc.detector_radius:g} mm, waist {sc.detector_waist:g} mm, d={sc.d:g}; "
            f"feedback link latency {sc.feedback.latency_steps} samples, drop probability "
            f"{sc.feedback.drop_probability:g}")
        if not self.wait_for_start:
            self.begin()

    def on_scenario_change(self, scenario: object) -> str | None:
        return "the photodetector's parameters are fixed for a run; restart the node to change them"

    def on_theta(self, theta: float) -> None:
        self.theta_latest = theta
        self.fresh_theta = True
        if self.scenario.mode == "lockstep":
            self.thetas.append(theta)
            self.drain()

    def on_alpha(self, alpha: float) -> None:
        self.alpha_latest = alpha
        self.fresh_alpha = True
        if self.scenario.mode == "lockstep":
            self.alphas.append(alpha)
            self.drain()

    def on_theta_info(self, theta: float, info: dict[str, Any] | None) -> None:
        slot = self.sample_slot(info)
        self.theta_slot = self.slot_index if slot is None else slot
        self.on_theta(theta)

    def on_alpha_info(self, alpha: float, info: dict[str, Any] | None) -> None:
        slot = self.sample_slot(info)
        self.alpha_slot = self.slot_index if slot is None else slot
        self.on_alpha(alpha)

    @property
    def slot_index(self) -> int:
        """Real time: the slot this node is serving."""
        return 0 if self.run_clock is None else self.run_clock.next_slot - 1

    def drain(self) -> None:
        while self.thetas and self.alphas and not self.done:
            self.process(self.thetas.popleft(), self.alphas.popleft())

    def process(self, theta: float, alpha: float) -> None:
        sc = self.scenario
        # The feedback goes first: it is the only output on the loop's critical path.
        uniform = float(self.link_rng.random()) if sc.feedback.drop_probability > 0.0 else None
        delivered, theta_out, alpha_out = self.link.transmit(theta, alpha, uniform)
        slot_out = 0
        if self.realtime:
            # the tags travel with the link's queue: same latency, same losses
            self.slot_tags.append(min(self.theta_slot, self.alpha_slot))
            if len(self.slot_tags) > sc.feedback.latency_steps:
                slot_out = self.slot_tags.popleft()
        if delivered:
            self.publish("feedback_beam_position", theta_out)
            self.publish("feedback_aperture_position", alpha_out)
            if self.realtime:
                self.publish("feedback_sample_slot", float(slot_out))
            self.delivered += 1
        if self.ticks:
            self.publish("feedback_delivered", float(self.delivered))
        y = pointing_error_scalar(theta, alpha, self.theta_star, sc.d)
        gain = theta / (sc.channel.c_p * sc.channel.I0)
        irradiance = self.irradiance(gain, y)
        self.publish("pointing_error", y)
        self.publish("irradiance", irradiance)
        self.y_stats.add(y)
        self.k += 1
        if self.k >= sc.steps:
            self.finish()

    def report_extras(self) -> dict[str, Any]:
        extras: dict[str, Any] = {"feedback_sent": self.link.sent, "feedback_lost": self.link.lost,
                                  "feedback_delivered": self.delivered, "pointing_error": self.y_stats.as_dict()}
        if self.scenario.mode == "realtime":
            extras["stale_inputs"] = self.stale_inputs
        return extras

    def inputs_complete(self, sample: int) -> bool:
        return (self.fresh_theta and self.fresh_alpha and self.theta_slot >= sample
                and self.alpha_slot >= sample)

    def on_period(self) -> None:
        # Real time: a period whose beam or aperture sample had not arrived uses the held one.
        if not self.inputs_complete(self.sample_in_progress(self.period_now)):
            self.stale_inputs += 1
        self.fresh_theta = self.fresh_alpha = False
        self.process(self.theta_latest, self.alpha_latest)


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(PhotodetectorFeedback, args))


if __name__ == "__main__":
    main()
