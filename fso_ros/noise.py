"""Seeded noise streams, one per subsystem and run, shared by the simulator and the nodes.

Every stream is a :class:`numpy.random.Generator` (PCG64) seeded by
``SeedSequence(seed, spawn_key=(stream, run_index))``: run ``j`` of a vectorised
simulation and a ROS node working on run ``j`` draw exactly the same numbers,
whether they draw them one at a time or in blocks.
"""

from __future__ import annotations

import numpy as np

#: Stream identifiers (part of the spawn key; never renumber them).
CHANNEL_STREAM = 0
APERTURE_STREAM = 1
FEEDBACK_STREAM = 2


def stream(seed: int, stream_id: int, run_index: int = 0) -> np.random.Generator:
    """The generator of subsystem ``stream_id`` for run ``run_index`` of ``seed``."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(stream_id, run_index))))


def block(generators: list[np.random.Generator], steps: int, kind: str = "normal") -> np.ndarray:
    """Draw ``steps`` values from each generator; column ``j`` comes from ``generators[j]``.

    ``kind`` is ``normal`` (standard normal) or ``uniform`` ([0, 1)).
    """
    out = np.empty((steps, len(generators)))
    for j, generator in enumerate(generators):
        out[:, j] = generator.standard_normal(steps) if kind == "normal" else generator.random(steps)
    return out
