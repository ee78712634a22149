r"""The control law of the loop, one implementation for the simulator, lockstep and real time.

The controller receives measurements :math:`(\theta_s, \alpha_s)` of sample ``s`` over the
feedback link, at least ``L`` samples late and sometimes not at all. At sample ``k`` it keeps

* ``base``: its estimate of :math:`\tilde x_{k-L}` — the newest delivered measurement of sample
  ``k - L`` itself, or, when that one was lost or is late, the newest older measurement
  :math:`\tilde x_s` predicted forward with the controls it sent itself,

  .. math:: \hat x_{j+1} = \mathbb{A}\hat x_j + \mathbb{B}\tilde u_j, \qquad j = s, \dots, k-L-1;

* the controls :math:`\tilde u_{k-L}, \dots, \tilde u_{k-1}` it published,

and applies :math:`\tilde u_k = -\mathbb{K} z_k`, :math:`z_k = (\hat x_{k-L}, \tilde u_{k-L},
\dots, \tilde u_{k-1})`, :math:`u_k = u^* + \tilde u_k`. With the predictor gain of
:mod:`fso_ros.delay_design` this is the minimum-variance predictor of the reference when
``K_x = K_0``; with the ``min_epsilon`` gain of Theorem 1 on the augmented plant it is the same
state feedback on the same state. The ``fixed`` law (the paper's 2-entry K) applies K to the held
measurement itself, without prediction, as the paper does.

Assumptions (stated in docs/control.md): the control of sample k is applied at the step k -> k+1
(real time: the transmitter adds a late one to the next step's and applies no correction in a sample
without one, which :meth:`ScalarControlLaw.skip_to` records as 0; the next measurement reveals a slip);
before the first measurement the loop is at rest at the
operating point, :math:`\tilde x_s = 0` and :math:`\tilde u_s = 0` for :math:`s \le 0`, which
is exactly the state the channel and aperture start from.

The law is written once, as :func:`law_step` on plain values: the controller node runs it through
:class:`ScalarControlLaw`, and the simulator's kernel (:mod:`fso_ros.loop_kernel`) compiles the same
function with numba, so run ``j`` of a simulation and a node of run index ``j`` perform the same
floating-point operations in the same order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: Extra samples of control history kept beyond ``L`` for measurements older than the design
#: latency (real time); a measurement older than ``L + EXTRA_HISTORY`` samples is not used.
EXTRA_HISTORY = 64


@dataclass(frozen=True)
class LawSpec:
    """What defines a control law: gain, design latency, prediction, and the plant it predicts with.

    ``K`` has ``2 + L`` entries for a latency-aware law (``predict``) and 2 for the ``fixed`` law.
    ``A`` (2x2) and ``B`` (2x1) are the deviation plant of eq. (7); ``x_star``, ``u_star`` the
    operating point; ``c_p``, ``c_l`` recover the state from the measured positions.
    """

    K: tuple[float, ...]
    latency_steps: int
    predict: bool
    A: tuple[tuple[float, float], tuple[float, float]]
    B: tuple[float, float]
    x_star: float
    u_star: float
    c_p: float
    c_l: float

    def __post_init__(self) -> None:
        expected = 2 + self.latency_steps if self.predict else 2
        if len(self.K) != expected:
            raise ValueError(f"the gain has {len(self.K)} entries; this law needs {expected} "
                             f"(latency {self.latency_steps}, {'predicting' if self.predict else 'fixed'})")


#: :func:`law_step` events: nothing to count, a measurement older than ``L`` was predicted
#: forward, a measurement was older than the history and not used.
EVENT_NONE, EVENT_PREDICTED, EVENT_TOO_OLD = 0, 1, 2


def control_at(history: Any, off: int, size: int, sample: int) -> float:
    """The control :math:`\tilde u` sent at ``sample`` (0 before sample 0: at rest)."""
    return 0.0 if sample < 0 else history[off + sample % size]


def advance_base(k: int, L: int, base_p: float, base_l: float, base_at: int, history: Any, off: int,
                 size: int, law: Any) -> tuple[float, float, int]:
    """Move the estimate to sample ``k - L`` with the control sent at ``k - L - 1`` (an estimate that
    already refers to ``k - L`` or later, after a fresher measurement, stays); returns
    ``(base_p, base_l, base_at)``."""
    target = k - L
    if base_at < target:
        hu = control_at(history, off, size, target - 1)
        p = law[2] * base_p + law[3] * base_l + law[6] * hu
        base_l = law[4] * base_p + law[5] * base_l + law[7] * hu
        return p, base_l, target
    return base_p, base_l, base_at


def deviation(theta: float, alpha: float, law: Any) -> tuple[float, float]:
    r"""The deviation state :math:`(\theta/c^p - x^*, \alpha/c^l)` of measured positions (``law`` as
    in :func:`law_step`); ``x / 1.0`` is ``x`` exactly, so the division (on the loop's critical
    path) is skipped for the paper's unit gains."""
    x_p = (theta if law[10] == 1.0 else theta / law[10]) - law[8]
    x_l = alpha if law[11] == 1.0 else alpha / law[11]
    return x_p, x_l


def law_output(k: int, L: int, base_p: float, base_l: float, history: Any, off: int, size: int, law: Any,
               K_u: Any) -> float:
    r""":math:`u_k = u^* - \mathbb{K} z_k` from the estimate and the past controls; records
    :math:`\tilde u_k` in slot ``k`` of the history."""
    u_dev = -(law[0] * base_p + law[1] * base_l)
    for j in range(L):
        u_dev = u_dev - K_u[j] * control_at(history, off, size, k - L + j)
    # (size 1, no latency: slot 0 without an integer division)
    history[off + (k % size if size > 1 else 0)] = u_dev
    return law[9] + u_dev


def law_step(k: int, delivered: bool, theta: float, alpha: float, given: bool, sample: int, L: int,
             predict: bool, base_p: float, base_l: float, base_sample: int, base_at: int, history: Any,
             off: int, size: int, law: Any, K_u: Any) -> tuple[float, float, float, int, int, int]:
    r"""One sample ``k`` of the law for one run, in plain values: the one writing of the law.

    :class:`ScalarControlLaw` (the controller node) calls it with lists, and
    :mod:`fso_ros.loop_kernel` compiles this same function for the simulator (arrays; every run's
    history a slice ``off .. off + size - 1`` of one array), so both run the same operations in
    the same order.

    Parameters
    ----------
    k
        The sample.
    delivered, theta, alpha
        Whether a measurement arrived now, and its positions.
    given, sample
        Whether the sample it was taken at is known (real time), and that sample; otherwise it is
        ``k - L``, the link's latency.
    L, predict
        The law's latency (0 for the ``fixed`` law) and whether it predicts.
    base_p, base_l, base_sample, base_at
        The law's estimate, the sample of its newest measurement and the sample it refers to.
    history, off, size
        The ring of past controls (slot ``s`` at ``off + s % size``); slot ``k`` is written.
    law
        ``(k_p, k_l, a11, a12, a21, a22, b1, b2, x_star, u_star, c_p, c_l)``.
    K_u
        The gains of the past controls (``L`` entries).

    Returns
    -------
    tuple
        ``(u, base_p, base_l, base_sample, base_at, event)`` with :math:`u_k = u^* + \tilde u_k`
        and ``event`` one of :data:`EVENT_NONE`, :data:`EVENT_PREDICTED`, :data:`EVENT_TOO_OLD`.
    """
    event = EVENT_NONE
    if not predict:
        if delivered:
            base_p, base_l = deviation(theta, alpha, law)
    elif delivered and not given:
        # sample k - L: it replaces the estimate (no prediction to make)
        base_p, base_l = deviation(theta, alpha, law)
        base_sample = k - L
        base_at = k - L
    else:
        base_p, base_l, base_at = advance_base(k, L, base_p, base_l, base_at, history, off, size, law)
        taken = sample if given else k - L
        if delivered and taken > base_sample:
            x_p, x_l = deviation(theta, alpha, law)
            age = k - taken
            if age == L:
                base_p = x_p
                base_l = x_l
                base_sample = taken
                base_at = taken
            elif age > size:
                event = EVENT_TOO_OLD
            else:
                # older than L: predict forward over the controls sent since; fresher than L: used as
                # the estimate of x~_{k-L} (the law's state has no slot for a fresher measurement)
                for j in range(k - age, k - L):
                    hu = control_at(history, off, size, j)
                    p = law[2] * x_p + law[3] * x_l + law[6] * hu
                    x_l = law[4] * x_p + law[5] * x_l + law[7] * hu
                    x_p = p
                if age > L:
                    event = EVENT_PREDICTED
                base_p = x_p
                base_l = x_l
                base_sample = taken
                base_at = taken if taken > k - L else k - L
    return law_output(k, L, base_p, base_l, history, off, size, law, K_u), base_p, base_l, base_sample, base_at, event


def law_parameters(spec: LawSpec) -> tuple[float, ...]:
    """The ``law`` tuple of :func:`law_step` for ``spec``."""
    (a11, a12), (a21, a22) = spec.A
    return (float(spec.K[0]), float(spec.K[1]), float(a11), float(a12), float(a21), float(a22),
            float(spec.B[0]), float(spec.B[1]), float(spec.x_star), float(spec.u_star), float(spec.c_p),
            float(spec.c_l))


class ScalarControlLaw:
    """The control law's state for one run; call :meth:`step` once per sample (the controller node).

    Each sample is :func:`law_step`, the function the simulator's kernel compiles, on this
    object's state (plain floats and a list of past controls), so a node and run ``j`` of the
    simulator agree exactly; test/test_loop_kernel.py and test/test_control_law.py check it.

    Parameters
    ----------
    spec
        The law.
    extra_history
        Controls kept beyond ``L`` for re-predicting older measurements (0 where every
        measurement arrives exactly ``L`` samples late or not at all: the simulator, lockstep).
    """

    def __init__(self, spec: LawSpec, extra_history: int = EXTRA_HISTORY) -> None:
        self.spec = spec
        self.L = spec.latency_steps if spec.predict else 0
        self.law = law_parameters(spec)
        self.K_u = [float(v) for v in spec.K[2:]]
        self.size = self.L + 1 + (extra_history if spec.predict else 0)
        #: ring of past controls u~; slot j lives at j % size (zeros: at rest before sample 0)
        self.history = [0.0] * self.size
        self.base_p = 0.0
        self.base_l = 0.0
        #: sample index of the newest measurement in ``base`` (-1: none yet, the at-rest state)
        self.base_sample = -1
        #: the sample ``base`` estimates: k - L, or later after a measurement fresher than L (real time)
        self.base_at = -1 - self.L
        self.k = 0
        self.too_old = 0
        self.predicted = 0

    def step(self, delivered: bool, theta: float, alpha: float, sample: int | None = None) -> float:
        """Sample ``k``: take what was delivered, return :math:`u_k`.

        ``delivered`` marks a measurement received now; ``theta``/``alpha`` are its positions and
        ``sample`` the sample it was taken at (default ``k - L``, the link's latency). Without a
        delivery the law keeps predicting.
        """
        u, self.base_p, self.base_l, self.base_sample, self.base_at, event = law_step(
            self.k, bool(delivered), float(theta), float(alpha), sample is not None,
            0 if sample is None else int(sample), self.L, self.spec.predict, self.base_p, self.base_l,
            self.base_sample, self.base_at, self.history, 0, self.size, self.law, self.K_u)
        if event == EVENT_PREDICTED:
            self.predicted += 1
        elif event == EVENT_TOO_OLD:
            self.too_old += 1
        self.k += 1
        return u

    def skip_to(self, k: int) -> None:
        """Real time: samples ``self.k .. k-1`` passed without a control (missed slots); the channel
        applied no correction in them (u = u*, the transmitter node's rule), so the history records
        u~ = 0 for each."""
        while self.k < k:
            if self.spec.predict:
                self.base_p, self.base_l, self.base_at = advance_base(
                    self.k, self.L, self.base_p, self.base_l, self.base_at, self.history, 0, self.size, self.law)
            self.history[self.k % self.size] = 0.0
            self.k += 1
