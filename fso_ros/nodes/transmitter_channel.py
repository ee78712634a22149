"""``transmitter_channel``: the lognormal channel state of eq. (2) and the transmitted beam position.

Subscribes ``fso/control`` (u_k), publishes ``fso/beam_position`` (theta_k = c^p x^p_k).
Lockstep: theta_0 at start, then theta_{k+1} after u_k arrives. Real time: slot 0
publishes theta_0; slot k >= 1 first steps x^p with u_{k-1} (the control published during sample
k - 1, by its source timestamp), then publishes theta_k, so an on-time real-time loop has the same
one-step structure as lockstep. A late control is added to the next step's; a step without one
applies u* (no correction). After missed slots it steps once per slot passed, so theta published
in slot k is always x^p_k.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fso_ros import noise
from fso_ros.errors import SimulationError
from fso_ros.models.channel import check_positive, step_scalar
from fso_ros.ros.node import FsoNode
from fso_ros.ros.run import run_node


class TransmitterChannel(FsoNode):
    period_phase = 0.0

    def __init__(self) -> None:
        super().__init__("transmitter_channel")
        ch = self.scenario.channel
        self.rng = noise.stream(self.scenario.seed, noise.CHANNEL_STREAM, self.run_index)
        self.x_p = ch.operating_point
        self.k = 0
        self.slot = 0  # real-time slots served
        self.u_latest = 0.0
        # Real time: a control belongs to the sample in progress when it was published (its source
        # timestamp; the controller labels its law's history the same way) and is applied at that
        # sample's step; one that arrives after its step is applied at the next one, added to that
        # step's own (the increments b u add up, so the total correction is kept); a step without a
        # control applies u* (no correction: a held rate command would integrate on).
        self.u_star = (1.0 - ch.a_p) * ch.operating_point / ch.b_p
        self.pending_controls: list[tuple[int, float]] = []
        self.late_controls = 0
        self.steps_without_control = 0
        self.pub = self.publisher("beam_position")
        if self.scenario.mode == "realtime":
            self.subscribe("control", self.on_control_info, initial=0.0, with_info=True)
        else:
            self.subscribe("control", self.on_control, initial=0.0)
        self.get_logger().info(
            f"channel: sigma2={ch.sigma2:g}, tau_c={ch.tau_c:g} s, I0={ch.I0:g} mm, drift '{ch.drift}', "
            f"scheme '{ch.scheme}', K={ch.K:.6g}, r_p={ch.r_p:.6g}, dt={ch.dt:g} s, mode '{self.scenario.mode}'")
        if not self.wait_for_start:
            self.begin()

    def on_begin(self) -> None:
        if self.scenario.mode == "lockstep":
            self.publish("beam_position", self.scenario.channel.c_p * self.x_p)

    def advance(self, u: float) -> None:
        ch = self.scenario.channel
        self.x_p = step_scalar(self.x_p, u, float(self.rng.standard_normal()), ch)
        self.k += 1
        if not (self.x_p > 0.0 and math.isfinite(self.x_p)):
            try:
                check_positive(np.array([self.x_p]), self.k, ch)
            except SimulationError as exc:
                self.get_logger().fatal(str(exc))
                raise

    def on_control_info(self, u: float, info: dict[str, Any] | None) -> None:
        self.u_latest = u
        sample = self.sample_slot(info)
        self.pending_controls.append((self.k if sample is None else sample, u))

    def control_for_step(self, k: int) -> float:
        """Real time: the control of the step k -> k + 1 (see the constructor's comment)."""
        due = [u for sample, u in self.pending_controls if sample <= k]
        if not due:
            self.steps_without_control += 1
            return self.u_star
        self.pending_controls = [(sample, u) for sample, u in self.pending_controls if sample > k]
        self.late_controls += len(due) - 1
        return self.u_star + sum(u - self.u_star for u in due)

    def on_control(self, u: float) -> None:
        self.u_latest = u
        if self.done or not self.started:
            return
        self.advance(u)
        if self.k < self.scenario.steps:
            self.publish("beam_position", self.scenario.channel.c_p * self.x_p)
        else:
            self.finish()

    def on_period(self) -> None:
        # The state belongs to the slot served: after missed slots the channel catches up with the
        # newest control held over them (the physical beam does not wait for a late process), so
        # the slot a sample was published in is the sample's time, which the controller uses as its age.
        assert self.run_clock is not None
        slot = self.run_clock.next_slot - 1
        if self.slot == 0:
            self.k = slot  # a node that joins a running schedule starts at its first slot
        while self.k < slot:
            self.advance(self.control_for_step(self.k))
        self.slot += 1
        self.publish("beam_position", self.scenario.channel.c_p * self.x_p)
        if self.slot >= self.scenario.steps:
            self.finish()


    def report_extras(self) -> dict[str, Any]:
        if self.scenario.mode != "realtime":
            return self.extra_report
        return {"steps_without_control": self.steps_without_control, "late_controls": self.late_controls}


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(TransmitterChannel, args))


if __name__ == "__main__":
    main()
