"""``photodetector_feedback``: pointing error, received irradiance, and the emulated feedback link.

Subscribes ``fso/beam_position`` and ``fso/aperture_position``; publishes
``fso/pointing_error`` (y_k = d(theta_k - alpha_k - theta*)), ``fso/irradiance``
(turbulence fading x^p/I0 times the fraction of the Gaussian beam on the detector)
and relays (theta_k, alpha_k) over the feedback link (latency ``feedback.latency_steps``,
seeded losses ``feedback.drop_probability``) as ``fso/feedback/beam_position`` and
``fso/feedback/aperture_position``. Unless the link is ideal it also publishes
``fso/feedback/delivered``, the running count of delivered samples, after each
sample, so the controller in lockstep knows what to wait for (lockstep only).

In real time the detector pairs the beam and aperture positions of one sample: each position is
labelled with the slot it was published in (its DDS source timestamp), and the pointing error,
the irradiance and the relayed measurement of sample j are computed from theta_j and alpha_j
only, never from positions of two different samples. A pair that completes after its slot's
deadline is processed late, in a later period; a slot whose beam or aperture sample can no longer
arrive (a later one of the same source has, and DDS delivers one writer's samples in order) is
skipped (``unpaired_samples``). Every relayed measurement carries ``fso/feedback/sample_slot``,
the slot j of its pair, so that the controller knows the age of what it holds. The three feedback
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


#: Real time: positions kept waiting for their partner, per source. A source whose partner has stopped
#: publishing would otherwise grow its table by one entry a sample; beyond this the oldest are dropped
#: (their slots count as unpaired when they are decided).
MAX_PENDING_SLOTS = 1024


class SlotPairs:
    """Real time: beam (source 0) and aperture (source 1) positions paired by the slot they were published in.

    Slot j is decided once both sources have published a sample of slot j or later: DDS delivers one
    writer's samples in order, so a position of slot j that has not arrived by then never will (its
    source skipped the slot after missing it, or a newer sample overwrote it in the reader's history).
    A decided slot with both positions is a pair; one without is skipped and counted in ``unpaired``.
    Slots before both sources' first samples are not samples of the run and are not counted.
    """

    def __init__(self) -> None:
        self.positions: tuple[dict[int, float], dict[int, float]] = ({}, {})
        self.newest = [-1, -1]
        #: the oldest slot neither paired nor skipped yet (None: before the first pair)
        self.next_pair: int | None = None
        self.unpaired = 0

    def add(self, source: int, slot: int, value: float) -> None:
        """A position of ``source`` published in ``slot`` (one already decided is ignored)."""
        if self.next_pair is None or slot >= self.next_pair:
            self.positions[source][slot] = value
            self.newest[source] = max(self.newest[source], slot)

    @property
    def decided(self) -> int:
        """The newest decided slot (-1: none yet)."""
        return min(self.newest)

    def take(self) -> list[tuple[int, float, float]]:
        """The decided (slot, theta, alpha) pairs not taken yet, oldest first."""
        decided = self.decided
        thetas, alphas = self.positions
        if decided < 0:
            return []
        if self.next_pair is None:
            # the first pair: what came before both sources' first samples is dropped (add() ignores it later)
            self.next_pair = max(min(thetas), min(alphas))
            for positions in self.positions:
                for slot in [s for s in positions if s < self.next_pair]:
                    del positions[slot]
        pairs = []
        while self.next_pair <= decided:
            j = self.next_pair
            theta, alpha = thetas.pop(j, None), alphas.pop(j, None)
            if theta is None or alpha is None:
                self.unpaired += 1
            else:
                pairs.append((j, theta, alpha))
            self.next_pair = j + 1
        for positions in self.positions:
            if len(positions) > MAX_PENDING_SLOTS:
                for slot in sorted(positions)[:len(positions) - MAX_PENDING_SLOTS]:
                    del positions[slot]
        return pairs


class PhotodetectorFeedback(FsoNode):
    # Real time: the slot opens soon after the sources publish (phase 0) and waits, woken by each
    # arrival, for the beam and aperture samples of the sample in progress until late in the sample;
    # the pair is processed the moment it is complete. Waiting costs no CPU and nothing stale is ever
    # used (a pair that misses the deadline is processed in a later period), so the deadline only
    # bounds how long a slot may block before the next one opens.
    period_phase = 0.1
    input_deadline_phase = 0.95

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
        for key in ("pointing_error", "irradiance", "feedback_beam_position", "feedback_aperture_position"):
            self.publisher(key)
        # The delivered-count clock serves lockstep only: in real time the controller sees lost
        # samples as periods without a fresh measurement.
        self.ticks = not sc.feedback.ideal and sc.mode == "lockstep"
        if self.ticks:
            self.publisher("feedback_delivered")
        self.realtime = sc.mode == "realtime"
        self.pairs = SlotPairs()  # real time
        self.late_inputs = 0  # periods whose own sample's pair was not complete by the deadline
        #: real time: the slot tags travelling through the link with the positions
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

    def on_theta(self, theta: float) -> None:
        self.thetas.append(theta)
        self.drain()

    def on_alpha(self, alpha: float) -> None:
        self.alphas.append(alpha)
        self.drain()

    def on_theta_info(self, theta: float, info: dict[str, Any] | None) -> None:
        self.pairs.add(0, self.position_slot(info), theta)

    def on_alpha_info(self, alpha: float, info: dict[str, Any] | None) -> None:
        self.pairs.add(1, self.position_slot(info), alpha)

    def position_slot(self, info: dict[str, Any] | None) -> int:
        """Real time: the slot a position was published in (without a source timestamp: this node's)."""
        slot = self.sample_slot(info)
        return self.slot_index if slot is None else slot

    @property
    def slot_index(self) -> int:
        """Real time: the slot this node is serving."""
        return 0 if self.run_clock is None else self.run_clock.next_slot - 1

    def drain(self) -> None:
        while self.thetas and self.alphas and not self.done:
            self.process(self.thetas.popleft(), self.alphas.popleft())

    def process(self, theta: float, alpha: float, slot: int = 0) -> None:
        sc = self.scenario
        # The feedback goes first: it is the only output on the loop's critical path.
        uniform = float(self.link_rng.random()) if sc.feedback.drop_probability > 0.0 else None
        delivered, theta_out, alpha_out = self.link.transmit(theta, alpha, uniform)
        slot_out = 0
        if self.realtime:
            # the tags travel with the link's queue: same latency, same losses
            self.slot_tags.append(slot)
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
        if self.k >= sc.steps and not self.realtime:
            self.finish()

    def report_extras(self) -> dict[str, Any]:
        extras: dict[str, Any] = {"feedback_sent": self.link.sent, "feedback_lost": self.link.lost,
                                  "feedback_delivered": self.delivered, "pointing_error": self.y_stats.as_dict()}
        if self.realtime:
            extras["late_inputs"] = self.late_inputs
            extras["unpaired_samples"] = self.pairs.unpaired
        return extras

    def inputs_complete(self, sample: int) -> bool:
        # slot `sample` is decided: both its positions are here, or one of them can no longer come
        return self.pairs.decided >= sample

    def on_period(self) -> None:
        # Real time: every pair completed since the last period, in slot order (none when the pair of
        # the sample in progress is late: it is processed in a later period, never replaced by a held
        # position of another sample).
        if not self.inputs_complete(self.sample_in_progress(self.period_now)):
            self.late_inputs += 1
        for slot, theta, alpha in self.pairs.take():
            self.process(theta, alpha, slot)
        assert self.run_clock is not None  # on_period runs in a real-time slot (serve_period)
        if self.run_clock.served >= self.scenario.steps:
            self.finish()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(PhotodetectorFeedback, args))


if __name__ == "__main__":
    main()
