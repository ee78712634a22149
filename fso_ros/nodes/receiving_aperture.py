"""``receiving_aperture``: the Brownian receiving-aperture motion of eq. (6).

Publishes ``fso/aperture_position`` (alpha_k = c^l x^l_k). In lockstep it uses
``fso/control`` only as the step clock (sample k is complete when u_k exists); in real
time the motion does not depend on the control, so it does not subscribe at all, and the
state published in slot k is x^l_k (missed slots are caught up).
"""

from __future__ import annotations

from fso_ros import noise
from fso_ros.models.aperture import aperture_step_scalar
from fso_ros.ros.node import FsoNode
from fso_ros.ros.run import run_node


class ReceivingAperture(FsoNode):
    period_phase = 0.0

    def __init__(self) -> None:
        super().__init__("receiving_aperture")
        self.rng = noise.stream(self.scenario.seed, noise.APERTURE_STREAM, self.run_index)
        self.x_l = 0.0
        self.k = 0
        self.served = 0  # real-time periods served
        self.publisher("aperture_position")
        if self.scenario.mode == "lockstep":
            self.subscribe("control", self.on_control, initial=0.0)
        ap = self.scenario.aperture
        self.get_logger().info(f"aperture: a_l={ap.a_l:g}, r_l={ap.r_l:g}, c_l={ap.c_l:g}, "
                               f"mode '{self.scenario.mode}'")
        if not self.wait_for_start:
            self.begin()

    def on_begin(self) -> None:
        if self.scenario.mode == "lockstep":
            self.publish("aperture_position", self.scenario.aperture.c_l * self.x_l)

    def advance(self) -> None:
        self.x_l = aperture_step_scalar(self.x_l, float(self.rng.standard_normal()), self.scenario.aperture)
        self.k += 1

    def on_control(self, u: float) -> None:
        del u
        if self.scenario.mode != "lockstep" or self.done or not self.started:
            return
        self.advance()
        if self.k < self.scenario.steps:
            self.publish("aperture_position", self.scenario.aperture.c_l * self.x_l)
        else:
            self.finish()

    def on_period(self) -> None:
        # The state belongs to the slot served: after missed slots the motion catches up (the
        # physical aperture does not wait for a late process), so the slot a sample was published
        # in is the sample's time, which the controller uses as its age.
        assert self.run_clock is not None
        slot = self.run_clock.next_slot - 1
        if self.served == 0:
            self.k = slot  # a node that joins a running schedule starts its motion at its first slot
        while self.k < slot:
            self.advance()
        self.publish("aperture_position", self.scenario.aperture.c_l * self.x_l)
        self.served += 1
        if self.served >= self.scenario.steps:
            self.finish()


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(ReceivingAperture, args))


if __name__ == "__main__":
    main()
