"""Atomic writes of a node's JSON run report, progress reports from a background thread. No rclpy."""

from __future__ import annotations

import os
import threading
from pathlib import Path


class ReportWriter:
    """Atomic writes of one report file; :meth:`submit` hands the text to a daemon thread.

    Every text gets a sequence number when it is made, and the file only ever moves forward: a
    progress report still waiting in the thread never replaces a newer report written directly
    (e.g. the final one).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()  # one writer of the file at a time; guards _written
        self._wake = threading.Condition()  # guards _pending and _made
        self._pending: tuple[int, str] | None = None
        self._made = self._written = 0
        self._thread: threading.Thread | None = None

    def _number(self) -> int:
        with self._wake:
            self._made += 1
            return self._made

    def _write_if_newer(self, number: int, text: str) -> None:
        with self._lock:
            if number <= self._written:
                return
            tmp = self.path.with_name(self.path.name + ".tmp")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, self.path)
            self._written = number

    def write(self, text: str) -> None:
        self._write_if_newer(self._number(), text)

    def submit(self, text: str) -> None:
        number = self._number()
        with self._wake:
            self._pending = (number, text)  # a newer progress report replaces one not yet written
            self._wake.notify()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="fso_report_writer", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None:
                    self._wake.wait()
                (number, text), self._pending = self._pending, None
            try:
                self._write_if_newer(number, text)
            except OSError:
                pass  # a progress report is advisory; the final report is written synchronously
