"""The graph's synchronisation protocol on ``fso/sync``: announcements and the shared epoch. No rclpy."""

from __future__ import annotations

import json
import os
from pathlib import Path


#: Real time: sample 0 of a new schedule starts this long after its epoch is announced (delivery
#: and the switch of every listening node into its periodic loop take a few milliseconds).
START_LEAD_S = 0.25


#: This boot of this host ('' if unknown): CLOCK_MONOTONIC instants are comparable only within one.
try:
    BOOT_ID = Path("/proc/sys/kernel/random/boot_id").read_text(encoding="ascii").strip()
except OSError:
    BOOT_ID = ""


def announcement(node: str, mode: str, dt: float, epoch_source: str, epoch: float | None,
                 namespace: str = "/") -> str:
    """The JSON text a node (or the launcher) publishes on ``fso/sync``.

    ``epoch``: CLOCK_MONOTONIC seconds of sample 0 (only the epoch source sets it), valid on the
    host of ``boot_id``.
    """
    return json.dumps({"node": node, "namespace": namespace, "pid": os.getpid(), "mode": mode, "dt": dt,
                       "epoch_source": epoch_source, "epoch": epoch, "clock": "CLOCK_MONOTONIC",
                       "boot_id": BOOT_ID})
