"""``hinf_controller``: the latency-aware state feedback u_k = u* - K z_k (docs/control.md).

At start-up it designs the law of ``control.gain_source`` for the link latency
``feedback.latency_steps`` (``delay_aware``: the predictor/LQ gain with its Theorem 1
certificate; ``min_epsilon``: Theorem 1's optimum on the delay-augmented plant) or takes
``control.fixed_gain`` (``fixed``), and logs epsilon and K. It subscribes the relayed measurements
``fso/feedback/beam_position`` and ``fso/feedback/aperture_position`` and publishes
``fso/control`` through :class:`fso_ros.control_law.ScalarControlLaw`, whose
:func:`~fso_ros.control_law.law_step` the simulator compiles: when a measurement is lost or late it predicts forward with the controls it sent.

Lockstep learns which samples were delivered from ``fso/feedback/delivered`` (non-ideal links).
Real time learns the age of a measurement from ``fso/feedback/sample_slot`` (the slot it was
taken in), paired with the positions by publication sequence number: a delivery whose three
messages did not all arrive is not used (counted as ``unpaired_measurements``).
With ``control.open_loop`` it publishes u = 0 (still once per sample: the lockstep clock).
"""

from __future__ import annotations

from collections import deque
from typing import Any

from fso_ros.control_law import EXTRA_HISTORY, ScalarControlLaw
from fso_ros.design import resolve_law
from fso_ros.models.plant import augmented_plant
from fso_ros.ros.node import FsoNode
from fso_ros.ros.run import run_node


class HinfController(FsoNode):
    # Real time: the slot opens once the photodetector usually has relayed the sample and waits,
    # woken by each arrival, for the delivery the link owes this sample (taken L samples ago) until
    # late in the sample, leaving the channel time to receive the control before its next step.
    period_phase = 0.3
    input_deadline_phase = 0.85
    output_parameters = (
        ("control.gain", "the gain K in use, on z = (x~_{k-L}, u~_{k-L}, ..., u~_{k-1}) (2 + L entries; 2 for the "
                         "fixed law; absent in open loop)"),
        ("control.epsilon", "epsilon Theorem 1 certifies for K (designed laws only)"),
        ("control.delta", "delta of that certificate (designed laws only)"),
        ("control.verified_hinf_norm", "independently verified scaled H-infinity norm (<= 1)"),
        ("control.closed_loop_spectral_radius", "spectral radius of A_z - B_z K (< 1)"),
        ("control.latency_steps", "the feedback latency L the law is designed for"),
    )

    def __init__(self) -> None:
        super().__init__("hinf_controller")
        sc = self.scenario
        self.plant = augmented_plant(sc)
        self.law: ScalarControlLaw | None = None
        self.epsilon: float | None = None
        self.gain: list[float] | None = None
        if not sc.open_loop:
            resolved = resolve_law(sc, self.plant)
            # the scalar path of the simulator's law: same operations, same bits (test_control_law.py)
            self.law = ScalarControlLaw(resolved.spec, extra_history=EXTRA_HISTORY if sc.mode == "realtime" else 0)
            self.epsilon, self.gain = resolved.epsilon, list(resolved.spec.K)
            certified = ""
            if resolved.certificate is not None:
                v = resolved.certificate.verification
                origin = ("; from the design cache: certificate re-verified, optimality not re-proved"
                          if resolved.source == "cache" else "")
                certified = (f", epsilon = {resolved.epsilon:.6g} (Theorem 1, verified: scaled Hinf norm "
                             f"{v.scaled_hinf_norm:.6f} <= 1, rho = {v.closed_loop_spectral_radius:.4f}{origin})")
            self.get_logger().info(f"{resolved.gain_source} law for latency {sc.feedback.latency_steps}: "
                                   f"K = {self.gain}{certified}")
            outputs: dict[str, object] = {"control.gain": self.gain, "control.epsilon": resolved.epsilon,
                                          "control.latency_steps": sc.feedback.latency_steps}
            if resolved.certificate is not None:
                v = resolved.certificate.verification
                outputs.update({"control.delta": resolved.certificate.delta,
                                "control.verified_hinf_norm": v.scaled_hinf_norm,
                                "control.closed_loop_spectral_radius": v.closed_loop_spectral_radius})
            self.declare_outputs(outputs)
        else:
            self.get_logger().info("open loop: publishing u = 0")
        theta_star = sc.channel.c_p * sc.channel.operating_point
        self.thetas: deque[float] = deque()
        self.alphas: deque[float] = deque()
        self.ticks: deque[int] = deque()
        self.used = 0
        self.held = 0
        self.k = 0
        self.last_u = 0.0
        self.merged_periods = 0
        self.publisher("control")
        self.lossy = not sc.feedback.ideal and sc.mode == "lockstep"
        if sc.mode == "realtime":
            # (sequence number -> [theta, alpha, slot]) of deliveries not yet complete
            self.partial: dict[int, list[float | None]] = {}
            self.newest: tuple[int, float, float, int] | None = None  # (sequence, theta, alpha, slot)
            self.used_sequence = 0
            self.unpaired = 0
            self.subscribe("feedback_beam_position", lambda v, i: self.on_feedback(0, v, i), initial=theta_star,
                           with_info=True)
            self.subscribe("feedback_aperture_position", lambda v, i: self.on_feedback(1, v, i), initial=0.0,
                           with_info=True)
            self.subscribe("feedback_sample_slot", lambda v, i: self.on_feedback(2, v, i), initial=0.0,
                           with_info=True)
        else:
            self.subscribe("feedback_beam_position", self.on_theta, initial=theta_star)
            self.subscribe("feedback_aperture_position", self.on_alpha, initial=0.0)
            if self.lossy:
                self.subscribe("feedback_delivered", self.on_tick, initial=0.0)
        if not self.wait_for_start:
            self.begin()

    # ----- lockstep ------------------------------------------------------------------------
    def on_theta(self, theta: float) -> None:
        self.thetas.append(theta)
        self.step_lockstep()

    def on_alpha(self, alpha: float) -> None:
        self.alphas.append(alpha)
        self.step_lockstep()

    def on_tick(self, delivered: float) -> None:
        self.ticks.append(int(delivered))
        self.step_lockstep()

    def control(self, delivered: bool, theta: float, alpha: float, sample: int | None = None) -> float:
        if self.law is None:
            return 0.0
        return self.law.step(delivered, theta, alpha, sample)

    def emit(self, u: float | None) -> None:
        """Publish ``u`` (None: nothing this period) and count the sample towards ``run.steps``."""
        if u is not None:
            self.publish("control", u)
        self.k += 1
        if self.k >= self.scenario.steps:
            self.finish()

    def step_lockstep(self) -> None:
        while not self.done:
            if self.lossy:
                if not self.ticks:
                    return
                need = self.ticks[0]
                if need > self.used and not (self.thetas and self.alphas):
                    return
                self.ticks.popleft()
                if need > self.used:
                    # the delivered count grows by at most one per sample
                    theta, alpha = self.thetas.popleft(), self.alphas.popleft()
                    self.used += 1
                    self.emit(self.control(True, theta, alpha))
                else:
                    self.held += 1
                    self.emit(self.control(False, 0.0, 0.0))
            else:
                if not (self.thetas and self.alphas):
                    return
                theta, alpha = self.thetas.popleft(), self.alphas.popleft()
                self.used += 1
                self.emit(self.control(True, theta, alpha))

    # ----- real time -----------------------------------------------------------------------
    def on_feedback(self, index: int, value: float, info: dict[str, Any] | None) -> None:
        sequence = int(info.get("publication_sequence_number") or 0) if info else 0
        entry = self.partial.setdefault(sequence, [None, None, None])
        entry[index] = value
        if entry[0] is not None and entry[1] is not None and entry[2] is not None:
            del self.partial[sequence]
            if self.newest is None or sequence > self.newest[0]:
                self.newest = (sequence, entry[0], entry[1], int(entry[2]))
            # a delivery older than a complete one can no longer complete usefully
            for stale in [s for s in self.partial if s < sequence]:
                del self.partial[stale]
                self.unpaired += 1

    def inputs_complete(self, sample: int) -> bool:
        # the newest complete delivery is unused and was taken in the sample the link delivers now
        return (self.newest is not None and self.newest[0] > self.used_sequence
                and self.newest[3] >= sample - self.scenario.feedback.latency_steps)

    def on_period(self) -> None:
        # The control computed now is applied by the channel at the next sample after now, so it is
        # u_k of the sample k in progress (not of this node's slot label: a late period falls into
        # the next sample, and a measurement taken there would otherwise look younger than zero).
        k = self.sample_in_progress(self.period_now)
        fresh = self.newest is not None and self.newest[0] > self.used_sequence
        if self.law is None:
            u = 0.0
        elif k < self.law.k:
            # a second period within one sample (after a late one): this sample's control was sent
            # already, and the channel applies one control per step
            self.merged_periods += 1
            self.emit(None)
            return
        else:
            self.law.skip_to(k)
            if fresh and self.newest is not None:
                sequence, theta, alpha, sample = self.newest
                self.used_sequence = sequence
                u = self.control(True, theta, alpha, sample)
            else:
                u = self.control(False, 0.0, 0.0)
        if not fresh:
            self.held += 1
        self.used += int(fresh)
        self.last_u = u
        self.emit(u)

    def report_extras(self) -> dict[str, Any]:
        extras: dict[str, Any] = {"held_measurements": self.held, "epsilon": self.epsilon, "K": self.gain,
                                  "gain_source": None if self.law is None else self.scenario.gain_source}
        if self.law is not None:
            extras["predicted_from_older"] = self.law.predicted
            extras["too_old_measurements"] = self.law.too_old
        if self.scenario.mode == "realtime":
            extras["unpaired_measurements"] = self.unpaired
            extras["merged_periods"] = self.merged_periods
        return extras


def main(args: list[str] | None = None) -> None:
    raise SystemExit(run_node(HinfController, args))


if __name__ == "__main__":
    main()
