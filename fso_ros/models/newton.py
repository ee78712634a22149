"""Constants of the drift-implicit solve (:func:`fso_ros.models.channel.implicit_step`, the one
writing of the solve, which the nodes call and the simulator's compiled loop :mod:`fso_ros.loop_kernel`
compiles; numba freezes these values into the compiled code, and the kernel's cache key includes them)."""

#: Most iterations of one drift-implicit step before the solve counts as failed.
NEWTON_MAX_ITERATIONS = 60
#: Stop when the update is at most this, relative to max(1, |s|) (s = log x^p).
NEWTON_TOLERANCE = 1e-14
