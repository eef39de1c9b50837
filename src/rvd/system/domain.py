"""DDS domains of runs: valid ids, and a domain no one else on this machine is using (ROS-free).

Fast DDS opens UDP ports ``7400 + 250 d + offset`` for domain d (RTPS port mapping: discovery
7400 + 250 d, participant unicast 7410 + 250 d + 2 i ...), so d must stay at or below 232
(ports up to 65535); automatic ids keep every port below this machine's ephemeral range
(``/proc/sys/net/ipv4/ip_local_port_range``, from 32768 by default: d <= 101), as ROS 2's docs
advise, and skip 0, everyone's default.

A domain is free when nobody on this host has a DDS port of it bound (``/proc/net/udp`` and
``udp6``: a participant of any process, user or container sharing the network) and no other
run holds its lock file. :func:`lease` takes the lock (``fcntl.flock`` on
``$TMPDIR/rvd-ros-domains/<d>.lock``, released when the lease closes or the process dies), so
two runs that start at the same instant can never pick the same domain.

A lease can be held for a shell and every process started from it (``./scripts/ros2run --shell``,
D82): the lock's file descriptor is inherited by them, and :data:`LEASE_ENV` names the domain, so a
run started there on that ROS_DOMAIN_ID (``demo.sh``) takes it as its own instead of refusing it
as held by another run.
"""
from __future__ import annotations

import fcntl
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

PORT_BASE, DOMAIN_GAIN = 7400, 250       # RTPS well-known ports (DDSI-RTPS 9.6.1.1)
MAX_DOMAIN_ID = (65535 - PORT_BASE - 11) // DOMAIN_GAIN       # 232: participant 0's ports 7410/7411 + 250 d fit
LEASE_ENV = "RVD_DOMAIN_LEASE"       # the domain a parent leased for this process tree (ros2run --shell)


class DomainError(ValueError):
    """An invalid ROS_DOMAIN_ID, or no free one."""


def validate(domain_id) -> int:
    """The domain id as an int in 0..232; DomainError with the reason otherwise."""
    try:
        d = int(domain_id)
        if str(domain_id).strip() != str(d):
            raise ValueError
    except (TypeError, ValueError):
        raise DomainError(f"ROS_DOMAIN_ID {domain_id!r}: not an integer") from None
    if not 0 <= d <= MAX_DOMAIN_ID:
        raise DomainError(f"ROS_DOMAIN_ID {d}: must be in 0..{MAX_DOMAIN_ID} (Fast DDS opens UDP ports "
                          f"{PORT_BASE} + {DOMAIN_GAIN} x id + ..., at most 65535)")
    return d


def ports(domain_id: int) -> range:
    """The UDP ports Fast DDS may bind for a domain on this host."""
    start = PORT_BASE + DOMAIN_GAIN * domain_id
    return range(start, start + DOMAIN_GAIN)


def ephemeral_start() -> int:
    """First port of this machine's ephemeral range (32768 if it cannot be read)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def automatic_range() -> range:
    """Domain ids chosen automatically: 1 .. the last whose ports stay below the ephemeral range."""
    last = (ephemeral_start() - PORT_BASE - DOMAIN_GAIN) // DOMAIN_GAIN
    return range(1, max(2, min(last, MAX_DOMAIN_ID) + 1))


def bound_udp_ports() -> set[int]:
    """Local UDP ports bound on this host (IPv4 and IPv6), from /proc/net/udp{,6}."""
    out: set[int] = set()
    for name in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if len(parts) > 1 and ":" in parts[1]:
                try:
                    out.add(int(parts[1].rsplit(":", 1)[1], 16))
                except ValueError:
                    pass
    return out


def in_use(domain_id: int, bound: set[int] | None = None) -> bool:
    """True when a DDS participant of this host has a UDP port of the domain bound.

    Every Fast DDS participant binds its unicast ports (7410 + 250 d + 2 i, ...) whatever its
    transports; shared-memory files are not looked at (a killed process leaves them behind).
    """
    bound = bound_udp_ports() if bound is None else bound
    return any(p in bound for p in ports(domain_id))


def _lock_dir() -> Path:
    d = Path(os.environ.get("RVD_DOMAIN_LOCK_DIR") or Path(tempfile.gettempdir()) / "rvd-ros-domains")
    d.mkdir(mode=0o1777, parents=True, exist_ok=True)
    try:
        os.chmod(d, 0o1777)               # shared by every user of the machine, like /tmp
    except OSError:
        pass
    return d


@dataclass
class Lease:
    """A domain held by this process until :meth:`release` (or exit)."""
    domain_id: int
    _fd: int | None = None

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            except OSError:
                pass
            self._fd = None

    def __enter__(self) -> "Lease":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _try_lock(domain_id: int) -> int | None:
    path = _lock_dir() / f"{domain_id}.lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def lease(domain_id: int | None = None, *, require_free: bool = True, candidates=None) -> Lease:
    """A domain for one run: ``domain_id`` if given (DomainError when taken), else the first free one.

    ``require_free`` False skips the port check for an explicit id (a test that brings its own
    participants first). Automatic ids start at a place derived from the process id, so
    parallel runs rarely contend for the same lock.
    """
    if domain_id is not None:
        d = validate(domain_id)
        fd = _try_lock(d)
        ours = os.environ.get(LEASE_ENV) == str(d)      # leased for this process tree: its participants are ours
        if fd is None and ours:
            return Lease(d, None)
        if fd is None:
            raise DomainError(f"ROS_DOMAIN_ID {d} is held by another rvd run on this machine; choose another "
                              "(or leave it out: a free one is picked)")
        if require_free and not ours and in_use(d):
            os.close(fd)
            raise DomainError(f"ROS_DOMAIN_ID {d} already has DDS participants on this machine (other ROS 2 "
                              "nodes); choose another, or leave it out: a free one is picked")
        return Lease(d, fd)
    ids = list(candidates if candidates is not None else automatic_range())
    start = (os.getpid() * 7) % len(ids)
    bound = bound_udp_ports()
    for d in ids[start:] + ids[:start]:
        if in_use(d, bound):
            continue
        fd = _try_lock(d)
        if fd is None:
            continue
        if in_use(d):                      # bound between the scan and the lock
            os.close(fd)
            continue
        return Lease(d, fd)
    raise DomainError(f"no free ROS_DOMAIN_ID in {ids[0]}..{ids[-1]} on this machine")
