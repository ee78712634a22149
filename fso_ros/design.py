r"""The controller designs for a scenario's feedback link, and the law a run uses.

For a link of latency ``L`` (``feedback.latency_steps``) two gains on the delay-augmented
plant :math:`z_k = (\tilde x_{k-L}, \tilde u_{k-L}, \dots, \tilde u_{k-1})` are designed:

* ``min_epsilon``: Theorem 1's corrected joint LMI minimised over the gain
  (:func:`fso_ros.synthesis.synthesize`); for ``L = 0`` it is the design of the paper's plant;
* ``delay_aware``: the predictor/LQ gain of :mod:`fso_ros.delay_design`, which minimises
  ``var(y)`` under a delay-margin constraint, with the smallest epsilon Theorem 1 certifies for
  it (:func:`fso_ros.synthesis.certify_gain`).

Either raises :class:`~fso_ros.errors.SynthesisError` (exit 3) rather than return an
uncertified gain. Both look in the design cache first (:mod:`fso_ros.design_cache`: an entry is
re-verified with numpy only, which proves its certificate, not its optimality; ``source`` says
which it was) and write what they design there. :func:`law_spec` turns ``control.gain_source`` into the
:class:`~fso_ros.control_law.LawSpec` the simulator and the controller node run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from fso_ros.config import Scenario
from fso_ros.control_law import LawSpec
from fso_ros.delay_design import DelayAwareGain, delay_aware_gain, delay_margin_steps, reference_variance, \
    stationary_output_variance
from fso_ros.models.plant import AugmentedPlant, augmented_plant, delay_augmented, state_order


@dataclass(frozen=True)
class GainDesign:
    """One certified gain: K on z, its Theorem 1 result, and its latency figures."""

    K: np.ndarray
    certificate: Any  # fso_ros.certificate.HinfResult
    delay_margin_steps: int
    predicted_var: float
    #: "solver": designed now; "cache": loaded from :mod:`fso_ros.design_cache` and its certificate
    #: re-verified (which proves the certificate, not that epsilon is the optimum)
    source: str = "solver"

    def as_dict(self) -> dict[str, Any]:
        r = self.certificate
        return {"K": self.K.ravel().tolist(), "epsilon": r.epsilon, "delta": r.delta, "status": r.status,
                "solver": r.solver, "verification": r.verification.as_dict(),
                "delay_margin_steps": self.delay_margin_steps, "predicted_var": self.predicted_var,
                "source": self.source}


@dataclass(frozen=True)
class Design:
    """Both designs for one scenario."""

    plant: AugmentedPlant
    plant_z: AugmentedPlant
    latency_steps: int
    min_epsilon: GainDesign
    delay_aware: GainDesign
    delay_aware_gain: DelayAwareGain
    reference_var: float
    time_s: float

    @property
    def state_order(self) -> list[str]:
        return state_order(self.latency_steps)


def _gain_design(plant: AugmentedPlant, plant_z: AugmentedPlant, L: int, certificate: Any) -> GainDesign:
    K = np.asarray(certificate.K, dtype=float).reshape(1, -1)
    return GainDesign(K=K, certificate=certificate, delay_margin_steps=delay_margin_steps(plant, K, L),
                      predicted_var=stationary_output_variance(plant_z, K))


def min_epsilon_gain(plant: AugmentedPlant, latency_steps: int, solver: str) -> GainDesign:
    """Theorem 1's minimum-epsilon gain on the plant delay-augmented by ``latency_steps`` (design cache first)."""
    from fso_ros import design_cache

    L = int(latency_steps)
    plant_z = delay_augmented(plant, L)
    key = design_cache.design_key("min_epsilon", plant, L, solver)
    cached = design_cache.load(key, plant, plant_z)
    if cached is not None:
        return GainDesign(K=np.asarray(cached.certificate.K, dtype=float).reshape(1, -1),
                          certificate=cached.certificate, delay_margin_steps=cached.delay_margin_steps,
                          predicted_var=cached.predicted_var, source="cache")
    from fso_ros.synthesis import synthesize

    made = _gain_design(plant, plant_z, L, synthesize(plant_z, solver))
    design_cache.store(key, made.certificate, made.delay_margin_steps, made.predicted_var)
    return made


def design_min_epsilon(scenario: Scenario, plant: AugmentedPlant | None = None,
                       solver: str | None = None) -> GainDesign:
    """Theorem 1's minimum-epsilon gain on the delay-augmented plant of the scenario's latency."""
    plant = plant or augmented_plant(scenario)
    return min_epsilon_gain(plant, scenario.feedback.latency_steps, solver or scenario.solver)


def design_delay_aware(scenario: Scenario, plant: AugmentedPlant | None = None,
                       solver: str | None = None) -> tuple[GainDesign, DelayAwareGain]:
    """The ``delay_aware`` gain and its Theorem 1 certificate (design cache first)."""
    from fso_ros import design_cache

    plant = plant or augmented_plant(scenario)
    L = scenario.feedback.latency_steps
    solver = solver or scenario.solver
    plant_z = delay_augmented(plant, L)
    key = design_cache.design_key("delay_aware", plant, L, solver, design_cache.delay_aware_params(
        scenario.delay_margin_target, scenario.extra_latency_variance_factor))
    cached = design_cache.load(key, plant, plant_z)
    if cached is not None and cached.gain is not None:
        return GainDesign(K=np.asarray(cached.certificate.K, dtype=float).reshape(1, -1),
                          certificate=cached.certificate, delay_margin_steps=cached.delay_margin_steps,
                          predicted_var=cached.predicted_var, source="cache"), cached.gain
    from fso_ros.synthesis import certify_gain

    gain = delay_aware_gain(plant, L, scenario.delay_margin_target, scenario.extra_latency_variance_factor)
    made = _gain_design(plant, plant_z, L, certify_gain(plant_z, gain.K, solver))
    design_cache.store(key, made.certificate, made.delay_margin_steps, made.predicted_var, gain)
    return made, gain


def design(scenario: Scenario, solver: str | None = None) -> Design:
    """Both certified designs for the scenario's feedback latency."""
    start = time.perf_counter()
    plant = augmented_plant(scenario)
    L = scenario.feedback.latency_steps
    min_eps = design_min_epsilon(scenario, plant, solver)
    aware, gain = design_delay_aware(scenario, plant, solver)
    return Design(plant=plant, plant_z=delay_augmented(plant, L), latency_steps=L, min_epsilon=min_eps,
                  delay_aware=aware, delay_aware_gain=gain, reference_var=reference_variance(plant, L, 0.0),
                  time_s=time.perf_counter() - start)


def spec_from_gain(scenario: Scenario, plant: AugmentedPlant, K: Any, predict: bool) -> LawSpec:
    """The :class:`LawSpec` of gain ``K`` (``2 + L`` entries when ``predict``, else 2)."""
    return LawSpec(
        K=tuple(float(v) for v in np.asarray(K, dtype=float).ravel()),
        latency_steps=scenario.feedback.latency_steps, predict=predict,
        A=((float(plant.A[0, 0]), float(plant.A[0, 1])), (float(plant.A[1, 0]), float(plant.A[1, 1]))),
        B=(float(plant.B[0, 0]), float(plant.B[1, 0])),
        x_star=plant.x_star, u_star=plant.u_star, c_p=scenario.channel.c_p, c_l=scenario.aperture.c_l)


@dataclass(frozen=True)
class ResolvedLaw:
    """The law a run uses, and what it came from."""

    spec: LawSpec
    gain_source: str
    epsilon: float | None
    certificate: Any | None
    #: "solver", "cache" (see :class:`GainDesign`), or None for the fixed gain
    source: str | None = None

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"gain_source": self.gain_source, "K": list(self.spec.K),
                               "latency_steps": self.spec.latency_steps, "predict": self.spec.predict,
                               "epsilon": self.epsilon}
        if self.certificate is not None:
            out["verification"] = self.certificate.verification.as_dict()
            out["source"] = self.source
        return out


def resolve_law(scenario: Scenario, plant: AugmentedPlant | None = None) -> ResolvedLaw:
    """``control.gain_source`` as a law: designed (and certified) now, or the configured fixed gain."""
    plant = plant or augmented_plant(scenario)
    source = scenario.gain_source
    if source == "fixed":
        return ResolvedLaw(spec_from_gain(scenario, plant, scenario.fixed_gain, predict=False), source, None, None)
    if source == "min_epsilon":
        made = design_min_epsilon(scenario, plant)
    else:
        made, _ = design_delay_aware(scenario, plant)
    return ResolvedLaw(spec_from_gain(scenario, plant, made.K, predict=True), source, made.certificate.epsilon,
                       made.certificate, made.source)
