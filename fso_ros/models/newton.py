"""Constants of the drift-implicit Newton solve, shared by the scalar step
(:func:`fso_ros.models.channel.step_scalar`) and the simulator's compiled loop
(:mod:`fso_ros.loop_kernel`), which must stop on the same rule to give the same bits."""

#: Most Newton iterations of one drift-implicit step before the solve counts as failed.
NEWTON_MAX_ITERATIONS = 60
#: Stop when the Newton update is at most this, relative to max(1, |s|) (s = log x^p).
NEWTON_TOLERANCE = 1e-14
