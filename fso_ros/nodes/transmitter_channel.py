"""``transmitter_channel``: the lognormal channel state of eq-1 and the transmitted beam position.

Subscribes ``fso/control`` (u_k), publishes ``fso/beam_position`` (theta_k = c^p x^p_k).
Lockstep: theta_0 at start, then theta_{k+1} after u_k arrives. Real time: slot 0
publishes theta_0; slot k >= 1 first steps x^p with the newest control (zero-order hold:
u_{k-1} when the controller was on time, an older one otherwise), then publishes theta_k,
so an on-time real-time loop has the same one-step structure as lockstep.
"""

from __future__ import annotations

import math

import numpy as np

from fso_ros import noise
from fso_ros.errors import SimulationError
from fso_ros.models.channel import check_positive, step_scalar
from fso_ros.nodes.common import FsoNode, run_node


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
        self.pub = self.publisher("beam_position")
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

    def on_control(self, u: float) -> None:
        self.u_latest = u
        if self.scenario.mode != "lockstep" or self.done or not self.started:
            return
        self.advance(u)
        if self.k < self.scenario.steps:
            self.publish("beam_position", self.scenario.channel.c_p * self.x_p)
        else:
            self.finish()

    def on_period(self) -> None:
        if self.slot > 0:
            self.advance(self.u_latest)
        self.slot += 1
        self.publish("beam_position", self.scenario.channel.c_p * self.x_p)
        if self.slot >= self.scenario.steps:
            self.finish()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(TransmitterChannel, args))


if __name__ == "__main__":
    main()
