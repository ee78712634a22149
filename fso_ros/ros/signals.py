"""SIGINT/SIGTERM for processes that spin rclpy executors: record the signal, stop cleanly.

Measured with the PyPI wheels of ROS 2 Jazzy (rclpy 7.1.6, rmw_fastrtps_cpp):

* ``rclpy.experimental.EventsExecutor`` hangs in an untimed ``spin()``/``spin_once()`` when a
  signal arrives (rclpy's handler shuts the context down without waking it); a loop of timed
  ``spin_once`` calls is the only safe way to spin it (:func:`fso_ros.ros.spin.spin_until_shutdown`).
* With rclpy's own handlers SIGINT raises ``KeyboardInterrupt`` at an arbitrary point of Python
  code, possibly inside a callback. The handlers here only record the signal; the loop notices it
  when the current ``spin_once`` returns (7-10 ms with a 100 Hz timer), and no callback is
  interrupted.
* Swapping handlers must never leave a gap: uninstalling and re-installing rclpy's handlers
  around each loop left the default action in place for microseconds, and a SIGTERM sent just
  then killed the process in 10 of 12 trials. :class:`SignalGuard` therefore saves and restores
  the C-level action with libc's ``sigaction`` (one atomic swap per step).

No rclpy import: this module only touches the process's signal table.
"""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

from fso_ros.errors import GraphError


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _SigactionSnapshot:
    """The process's C-level action for one signal, saved and restored as opaque bytes with libc's
    ``sigaction`` (Linux/glibc): the only way to put rclpy's C++ handler back, since it is installed
    with ``sigaction`` behind Python's ``signal`` module, which can only install its own trampoline."""

    _libc: Any = None
    _size = 1024  # >= sizeof(struct sigaction) on every Linux ABI (152 bytes on x86_64)

    def __init__(self, signum: int, buf: Any) -> None:
        self.signum, self.buf = signum, buf

    @classmethod
    def take(cls, signum: int) -> _SigactionSnapshot | None:
        try:
            import ctypes

            if cls._libc is None:
                libc = ctypes.CDLL(None, use_errno=True)
                libc.sigaction.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
                libc.sigaction.restype = ctypes.c_int
                cls._libc = libc
            buf = ctypes.create_string_buffer(cls._size)
            if cls._libc.sigaction(signum, None, buf) != 0:
                return None
        except (OSError, AttributeError, ImportError):
            return None
        return cls(signum, buf)

    def restore(self) -> bool:
        return bool(self._libc.sigaction(self.signum, self.buf, None) == 0)


class _StopSignal:
    """Process-wide record of the stop signals received while a ``spin_until_shutdown``
    loop had its handlers installed."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.active = 0  # number of loops (guards) currently installed
        self.persistent = False  # install_stop_handlers() was called
        self.forward: dict[int, Any] = {}  # Python-level handlers replaced last


_STOP = _StopSignal()


def _install(sig: int) -> Any:
    """Put the recording handler in Python's table for ``sig``; return (and remember) the one it replaced."""
    previous = signal.signal(sig, _on_stop_signal)
    if previous is not _on_stop_signal:
        _STOP.forward[sig] = previous
    return previous


def _on_stop_signal(signum: int, frame: Any) -> None:
    """Python-level handler of SIGINT/SIGTERM while a loop runs: only records the signal."""
    if _STOP.active or _STOP.persistent:
        _STOP.signum = signum
        return
    # Outside a loop this handler is normally unreachable (the C-level action was restored). If
    # the interpreter still dispatches here, behave as the handler it replaced.
    previous = _STOP.forward.get(signum, signal.SIG_DFL)
    if callable(previous):
        previous(signum, frame)
    elif previous != signal.SIG_IGN:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)


def stop_signal() -> int | None:
    """The stop signal (SIGINT/SIGTERM) recorded in this process, or None: received during a
    ``spin_until_shutdown`` loop (:mod:`fso_ros.ros.spin`), or at any time after
    :func:`install_stop_handlers`. Sticky: once set, ``spin_until_shutdown`` returns at once and
    ``wait_for_matches`` raises :class:`StopRequested`."""
    return _STOP.signum


def install_stop_handlers() -> None:
    """Route SIGINT and SIGTERM to the stop record (:func:`stop_signal`) for the rest of the
    process's life, instead of only during ``spin_until_shutdown`` loops.

    For node processes, right after ``rclpy.init()``: without it, a signal arriving *between*
    two loops (start-up, ``wait_for_matches``) gets rclpy's handling, and SIGINT raises
    ``KeyboardInterrupt`` wherever the main thread is (measured: 8 of 12 SIGINTs sent right after
    a loop ended killed the process with a traceback). With it, every stop signal is only
    recorded and the next (or current) loop returns cleanly.

    rclpy's C++ handlers are replaced by one atomic swap each and no longer shut the context down
    (``spin_until_shutdown`` does when it stops). The only window left is inside
    ``rclpy.shutdown()`` (microseconds, at exit). Idempotent; main thread only.

    :raises RuntimeError: outside the main thread (Python only delivers signals there).
    """
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_stop_handlers() must be called from the main thread")
    if _STOP.persistent:
        return
    for sig in _STOP_SIGNALS:
        _install(sig)
    _STOP.persistent = True


class StopRequested(GraphError):
    """``wait_for_matches`` was interrupted by a stop signal or the shutdown of the context.

    A normal way to end a process, hence ``exit_code = 0``; a subclass of
    :class:`~fso_ros.errors.GraphError` so that ``except GraphError`` still catches it."""

    exit_code = 0


class SignalGuard:
    """Installs the recording handler for SIGINT and SIGTERM for the duration of a loop and
    puts back exactly the previous C-level actions (rclpy's C++ handlers included) afterwards,
    each step one atomic ``sigaction`` swap (see the module docstring).

    Without libc's ``sigaction`` or outside the main thread nothing is installed and rclpy's
    handlers keep working (``KeyboardInterrupt`` / ``ExternalShutdownException``)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self._saved: list[tuple[int, Any, _SigactionSnapshot]] = []

    def __enter__(self) -> SignalGuard:
        if not self.enabled or _STOP.persistent:  # persistent: our handler is already in place
            return self
        snaps = [snap for sig in _STOP_SIGNALS if (snap := _SigactionSnapshot.take(sig)) is not None]
        if len(snaps) < len(_STOP_SIGNALS):
            self.enabled = False
            return self
        _STOP.active += 1
        self._saved = [(int(snap.signum), _install(snap.signum), snap) for snap in snaps]
        return self

    def __exit__(self, *_exc: object) -> None:
        if not self._saved:
            return
        try:
            for sig, previous, snap in reversed(self._saved):
                if callable(previous) and previous is not _on_stop_signal:
                    # Python's table must point at the previous Python handler again (rclpy's
                    # SIGINT handler chains to it); the trampoline is a valid handler meanwhile.
                    signal.signal(sig, previous)
                # For SIG_DFL/SIG_IGN the table keeps _on_stop_signal, which forwards; calling
                # signal.signal(sig, SIG_DFL) here would open a window with the default action.
                snap.restore()
        finally:
            self._saved.clear()
            _STOP.active -= 1


def handlers_persistent() -> bool:
    """True once :func:`install_stop_handlers` routed the stop signals for the rest of the process."""
    return _STOP.persistent
