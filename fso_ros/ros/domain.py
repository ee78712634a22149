"""ROS domain ids: the environment of a graph's child processes, and leases of a free id among
the concurrent runs of this machine. No rclpy import."""

from __future__ import annotations

import errno
import fcntl
import os
import random
import socket
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fso_ros.errors import GraphError, ParameterError


#: Valid ROS_DOMAIN_ID range on Linux with Fast DDS (ports 7400 + 250 * id + ... stay below the
#: ephemeral port range).
DOMAIN_ID_MIN = 0
DOMAIN_ID_MAX = 101

#: Environment variable restricting the ids :class:`DomainLease` may hand out, e.g. ``"60-80"``
#: or ``"61,63,70-75"``. Unset: 1..101 (0 is the default domain of every other ROS user).
DOMAIN_IDS_ENV = "FSO_ROS_DOMAIN_IDS"


def _check_domain_id(domain_id: object, param: str = "domain_id") -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not DOMAIN_ID_MIN <= domain_id <= DOMAIN_ID_MAX:
        raise ParameterError(
            f"parameter '{param}' must be an integer in {DOMAIN_ID_MIN}..{DOMAIN_ID_MAX}, got {domain_id!r}")
    return domain_id


def ros_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a child process of the ROS graph: a copy of ``base`` (default ``os.environ``)
    with discovery restricted to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``),
    ``ROS_DOMAIN_ID``, Fast DDS as RMW and unbuffered Python output. The deprecated
    ``ROS_LOCALHOST_ONLY`` is removed so that it cannot override the discovery range.

    :raises ParameterError: if ``domain_id`` is not an integer in 0..101.
    """
    _check_domain_id(domain_id)
    env = dict(os.environ if base is None else base)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id),
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", PYTHONUNBUFFERED="1")
    return env


def parse_domain_ids(spec: str) -> list[int]:
    """Parse ``"60-80"``, ``"61,63,70-75"`` or ``"7"`` into a sorted list of distinct domain ids.

    :raises ParameterError: for malformed text or ids outside 0..101.
    """
    ids: set[int] = set()
    for part in filter(None, (p.strip() for p in str(spec).split(","))):
        try:
            lo_text, dash, hi_text = part.partition("-")
            lo, hi = int(lo_text), int(hi_text if dash else lo_text)
        except ValueError:
            raise ParameterError(f"domain id list {spec!r}: {part!r} is neither an integer nor a range 'a-b'") from None
        if lo > hi:
            raise ParameterError(f"domain id list {spec!r}: empty range {part!r}")
        for value in (lo, hi):
            _check_domain_id(value, param="domain id list")
        ids.update(range(lo, hi + 1))
    if not ids:
        raise ParameterError(f"domain id list {spec!r} is empty")
    return sorted(ids)


def _lock_dir(lock_dir: str | os.PathLike[str] | None) -> Path:
    return Path(tempfile.gettempdir()) / "fso_ros-domain-locks" if lock_dir is None else Path(lock_dir)


def _domain_in_use(domain_id: int, participants: int = 8) -> bool:
    """True if a DDS participant on this machine already holds one of the first unicast
    metatraffic ports of ``domain_id`` (RTPS port mapping: 7400 + 250*d + 10 + 2*p). Catches
    ROS processes of the domain that did not take a :class:`DomainLease`."""
    base = 7400 + 250 * domain_id + 10
    for p in range(participants):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.bind(("0.0.0.0", base + 2 * p))
            except OSError as exc:
                return exc.errno == errno.EADDRINUSE  # otherwise cannot tell (e.g. no IPv4): rely on the lock
    return False


def _open_lock(path: Path) -> int:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except PermissionError:
        return os.open(path, os.O_RDONLY | os.O_CLOEXEC)


class DomainLease:
    """Exclusive use of a ROS domain id among the processes of this machine that use leases.

    On construction the lease picks, in random order, an id from ``candidates`` (default: the
    ids of ``$FSO_ROS_DOMAIN_IDS``, else 1..101) minus ``exclude``, such that

    * an exclusive, non-blocking ``fcntl.flock`` on ``<lock_dir>/domain-<id>.lock`` succeeds
      (flock locks are per open file: they also exclude other leases of the same process), and
    * unless ``probe_ports`` is false, no DDS participant already listens on that domain's
      unicast discovery ports (catches ROS processes that did not take a lease).

    The lock is held until :meth:`release` (or the end of the ``with`` block, or garbage
    collection): keep the object for the lifetime of the run. Child processes do not inherit
    it (``subprocess`` closes descriptors), so the parent must hold it.

    :raises GraphError: if every candidate is taken.
    :raises ParameterError: for invalid candidates or exclusions.
    """

    def __init__(self, exclude: Iterable[int] = (), *, candidates: Iterable[int] | None = None,
                 lock_dir: str | os.PathLike[str] | None = None, probe_ports: bool = True) -> None:
        excluded = {_check_domain_id(i, param="exclude") for i in exclude}
        if candidates is None:
            spec = os.environ.get(DOMAIN_IDS_ENV)
            pool = parse_domain_ids(spec) if spec else list(range(1, DOMAIN_ID_MAX + 1))
        else:
            pool = sorted({_check_domain_id(i, param="candidates") for i in candidates})
        pool = [i for i in pool if i not in excluded]
        random.SystemRandom().shuffle(pool)
        self.lock_dir = _lock_dir(lock_dir)
        self._fd: int | None = None
        self.domain_id: int = -1
        self.lock_path: Path | None = None
        try:
            self.lock_dir.mkdir(mode=0o777, exist_ok=True)
            if self.lock_dir.stat().st_uid == os.getuid():
                os.chmod(self.lock_dir, 0o1777)  # shared between users, like /tmp
        except OSError as exc:
            raise GraphError(f"cannot create the domain lock directory {self.lock_dir}: {exc}") from exc
        busy: list[int] = []
        for domain_id in pool:
            path = self.lock_dir / f"domain-{domain_id}.lock"
            fd = _open_lock(path)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    busy.append(domain_id)
                    continue
                raise
            if probe_ports and _domain_in_use(domain_id):
                fcntl.flock(fd, fcntl.LOCK_UN)
                os.close(fd)
                busy.append(domain_id)
                continue
            self._fd, self.domain_id, self.lock_path = fd, domain_id, path
            try:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
            except OSError:  # read-only lock file of another user: the lock alone matters
                pass
            return
        raise GraphError(f"no free ROS domain id: all {len(pool)} candidate(s) are leased or in use"
                         + (f" (e.g. {sorted(busy)[:10]})" if busy else "")
                         + f"; set {DOMAIN_IDS_ENV} to another range or end the runs holding them")

    @property
    def held(self) -> bool:
        """True until :meth:`release`."""
        return self._fd is not None

    def release(self) -> None:
        """Give the id back (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            finally:
                os.close(fd)

    def environment(self, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """:func:`ros_environment` for this lease's domain id."""
        return ros_environment(self.domain_id, base)

    def __int__(self) -> int:
        return self.domain_id

    __index__ = __int__

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"DomainLease(domain_id={self.domain_id}, {'held' if self.held else 'released'})"


def choose_free_domain_id(exclude: Iterable[int] = (), **kwargs: Any) -> DomainLease:
    """Lease a domain id unlikely to be used by a concurrent run; see :class:`DomainLease`.

    Returns the lease, not a bare int: the id is only reserved while the lease is held. Use
    ``lease.domain_id`` (or ``int(lease)``) and keep ``lease`` alive for the whole run::

        with choose_free_domain_id() as lease:
            env = ros_environment(lease.domain_id)
    """
    return DomainLease(exclude, **kwargs)


def lease_domain_id(domain_id: int, *, lock_dir: str | os.PathLike[str] | None = None,
                    param: str = "--domain-id") -> DomainLease:
    """Lease exactly ``domain_id`` (an id the user chose) as :class:`DomainLease` does.

    :raises GraphError: with a one-line reason if the id is leased by another fso graph (naming the
        pid in its lock file) or a DDS participant of this machine already uses it.
    :raises ParameterError: if the id is not in 0..101.
    """
    _check_domain_id(domain_id, param=param)
    try:
        return DomainLease(candidates=[domain_id], lock_dir=lock_dir)
    except GraphError:
        pass
    path = _lock_dir(lock_dir) / f"domain-{domain_id}.lock"
    try:  # the pid a lease wrote into its lock file ('' if unknown)
        holder = path.read_text(encoding="ascii", errors="replace").strip()
    except OSError:
        holder = ""
    holder = holder if holder.isdigit() else ""
    locked = False
    try:
        fd: int | None = _open_lock(path)
    except OSError:
        fd = None
    if fd is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except OSError:
            locked = True
        finally:
            os.close(fd)
    if locked:
        who = f"another fso graph (pid {holder}, lock {path})" if holder else f"another fso graph (lock {path})"
    else:
        who = "another ROS 2 process of this machine (a DDS participant holds its discovery ports)"
    raise GraphError(f"{param} {domain_id} is already used by {who}: two graphs on one domain mix each other's "
                     "messages; choose another id, omit --domain-id to lease a free one, or pass --force-domain")
