"""What ``fso sweep`` installs on its Dask workers: the warm-up that loads the simulator's compiled kernel.

A worker process imports numba and loads :func:`fso_ros.loop_kernel.run_block` from numba's on-disk cache
the first time it runs the kernel (about a second, several on a loaded machine). Without a warm-up that
second falls into the first task of every worker, inside the sweep's timed window and on every worker at
once. :class:`KernelWarmUp` is a Dask worker plugin: registered by the client
(:func:`fso_ros.sweep.connect`), it runs :func:`warm_up` on every worker of the cluster before the call
returns, and on every worker that joins later when it starts, before it takes a task.

This module imports ``distributed`` (the plugin's base class), so only :mod:`fso_ros.sweep`'s
``connect`` and the workers import it, never the ``fso`` parser.
"""

from __future__ import annotations

import time
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

#: The plugin's name on the scheduler: registering it again replaces it (one warm-up per worker).
PLUGIN_NAME = "fso-ros-kernel-warm-up"


def warm_up() -> float:
    """Import the simulator and load its compiled kernel with a one-step, one-run simulation of the
    default scenario (open loop, lossy, latent link: every argument type of the kernel's one
    signature) and its compiled noise fills; returns the seconds it took."""
    start = time.perf_counter()
    from fso_ros.config import load_scenario
    from fso_ros.simulation import simulate_chunk, warm_compiled_fills

    scenario = load_scenario(None, overrides={"feedback.latency_steps": 1, "feedback.drop_probability": 0.5})
    simulate_chunk(scenario, None, 1, 0, 0, 1, 0)
    warm_compiled_fills()  # the noise fills of chunks of COMPILED_FILLS_MIN_SAMPLE_STEPS and more
    return time.perf_counter() - start


class KernelWarmUp(WorkerPlugin):  # type: ignore[misc]
    """Dask worker plugin: :func:`warm_up` when the worker starts (or when registered, on a running one)."""

    name = PLUGIN_NAME

    def __init__(self) -> None:
        self.seconds: float | None = None

    def setup(self, worker: Any) -> None:
        del worker
        self.seconds = warm_up()
