"""Two "hosts" on one machine: two network namespaces joined by a veth pair (Linux, root).

Plain Python around ``ip`` (iproute2); no ROS here. Used by ``tests/test_two_hosts.py``.

    with HostPair.create() as pair:          # raises Unavailable(reason) where it cannot be done
        cmd = pair.exec_prefix('a') + [exe, '--ros-args', ...]   # ip netns exec <ns-a> exe ...
        pair.counters('a')                   # {'rx_packets': ..., 'tx_packets': ..., ...} of veth a

Each namespace holds only ``lo`` (up) and its end of the veth, with an address of a private
/30 (default 10.213.7.1/30 in ``a``, 10.213.7.2/30 in ``b``) and no other route: nothing sent
inside can leave through the machine's own interfaces. The addresses exist only inside these
namespaces, so concurrent pairs (unique names per pair) do not collide. ``close()`` (also on
any failure during ``create``) kills nothing: stop the processes started inside first, then the
namespaces and with them the veth are deleted. Names carry the creating pid, so pairs left by a
killed run can be removed with ``remove_stale()`` (``python scripts/netns_hosts.py cleanup``).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

PREFIX = 'rvdnh'                     # namespace names: rvdnh<pid>x<token>-a / -b
NETNS_DIR = Path('/run/netns')


class Unavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``, no CAP_NET_ADMIN/CAP_SYS_ADMIN, no veth)."""


def find_ip() -> str | None:
    """Path of the ``ip`` tool (also when /usr/sbin is not on PATH), or None."""
    found = shutil.which('ip')
    if found:
        return found
    for p in ('/usr/sbin/ip', '/sbin/ip', '/usr/bin/ip', '/bin/ip'):
        if os.access(p, os.X_OK):
            return p
    return None


def _run(ip: str, *args, check=True) -> subprocess.CompletedProcess:
    proc = subprocess.run([ip, *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise subprocess.CalledProcessError(proc.returncode, [ip, *args], proc.stdout, proc.stderr)
    return proc


@dataclass
class HostPair:
    ip: str
    ns: dict            # side ('a', 'b') -> namespace name
    veth: dict          # side -> interface name inside that namespace
    addr: dict          # side -> IPv4 address (without the prefix length)
    prefixlen: int = 30
    _closed: bool = False

    # --- creation / removal ---------------------------------------------------------------

    @classmethod
    def create(cls, addr_a: str = '10.213.7.1', addr_b: str = '10.213.7.2', prefixlen: int = 30) -> 'HostPair':
        if sys.platform != 'linux':
            raise Unavailable(f'network namespaces need Linux (this is {sys.platform})')
        ip = find_ip()
        if ip is None:
            raise Unavailable("the 'ip' tool (iproute2) is not installed: apt-get install -y iproute2")
        if os.geteuid() != 0:
            raise Unavailable(f'creating network namespaces needs root (euid is {os.geteuid()})')
        token = f'{os.getpid()}x{secrets.token_hex(2)}'
        pair = cls(ip=ip, ns={'a': f'{PREFIX}{token}-a', 'b': f'{PREFIX}{token}-b'},
                   veth={'a': f'rv{token}a', 'b': f'rv{token}b'}, addr={'a': addr_a, 'b': addr_b},
                   prefixlen=prefixlen)
        assert all(len(v) <= 15 for v in pair.veth.values()), pair.veth     # IFNAMSIZ - 1
        try:
            pair._setup()
        except subprocess.CalledProcessError as exc:
            pair.close()
            what = ' '.join(exc.cmd[1:])
            raise Unavailable(f"'ip {what}' failed (exit {exc.returncode}): {(exc.stderr or '').strip()} "
                              f"(needs CAP_NET_ADMIN and CAP_SYS_ADMIN, and veth support)") from None
        except BaseException:
            pair.close()
            raise
        return pair

    def _setup(self) -> None:
        ip, ns, veth = self.ip, self.ns, self.veth
        _run(ip, 'netns', 'add', ns['a'])
        _run(ip, 'netns', 'add', ns['b'])
        # create both ends directly inside their namespaces: they never exist in the host's namespace
        _run(ip, 'link', 'add', veth['a'], 'netns', ns['a'], 'type', 'veth', 'peer', 'name', veth['b'],
             'netns', ns['b'])
        for side in ('a', 'b'):
            # no IPv6 inside (best effort): no neighbour-discovery packets on the veth, only what is sent to it
            subprocess.run(self.exec_prefix(side) + ['sh', '-c', 'for f in /proc/sys/net/ipv6/conf/*/disable_ipv6; '
                           'do echo 1 > "$f"; done'], capture_output=True, timeout=30)
            _run(ip, '-n', ns[side], 'link', 'set', 'lo', 'up')
            _run(ip, '-n', ns[side], 'addr', 'add', f'{self.addr[side]}/{self.prefixlen}', 'dev', veth[side])
            _run(ip, '-n', ns[side], 'link', 'set', veth[side], 'up')
        # programs must be able to run inside (ip netns exec also remounts /sys for the namespace)
        for side in ('a', 'b'):
            self.run(side, 'true')
        deadline = time.monotonic() + 5.0
        while not all(self.operstate(side) == 'UP' for side in ('a', 'b')):
            if time.monotonic() > deadline:
                raise RuntimeError(f'veth pair {veth} not up after 5 s: '
                                   f'{[self.operstate(side) for side in ("a", "b")]}')
            time.sleep(0.01)

    def close(self) -> list[str]:
        """Delete both namespaces (the veth goes with them). Returns error messages (empty: all gone)."""
        errors = []
        if self._closed:
            return errors
        for side in ('a', 'b'):
            if (NETNS_DIR / self.ns[side]).exists():
                proc = _run(self.ip, 'netns', 'del', self.ns[side], check=False)
                if proc.returncode != 0:
                    errors.append(f'ip netns del {self.ns[side]}: {proc.stderr.strip()}')
        # a veth end left in the host's namespace (only if creation went wrong halfway)
        for side in ('a', 'b'):
            if Path(f'/sys/class/net/{self.veth[side]}').exists():
                _run(self.ip, 'link', 'del', self.veth[side], check=False)
        self._closed = not errors
        return errors

    def __enter__(self) -> 'HostPair':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- use --------------------------------------------------------------------------------

    def exec_prefix(self, side: str) -> list[str]:
        """Command prefix that runs a program inside the namespace of ``side``."""
        return [self.ip, 'netns', 'exec', self.ns[side]]

    def run(self, side: str, *cmd, check=True) -> subprocess.CompletedProcess:
        proc = subprocess.run(self.exec_prefix(side) + list(cmd), capture_output=True, text=True, timeout=30)
        if check and proc.returncode != 0:
            raise subprocess.CalledProcessError(proc.returncode, proc.args, proc.stdout, proc.stderr)
        return proc

    def counters(self, side: str) -> dict:
        """Statistics of the veth end of ``side`` (``ip -s link``): rx/tx packets, bytes, dropped; rx multicast."""
        out = _run(self.ip, '-n', self.ns[side], '-j', '-s', 'link', 'show', 'dev', self.veth[side]).stdout
        stats = json.loads(out)[0]['stats64']
        counters = {f'{d}_{k}': int(stats[d][k]) for d in ('rx', 'tx') for k in ('packets', 'bytes', 'dropped')}
        counters['rx_multicast'] = int(stats['rx'].get('multicast', 0))
        return counters

    def operstate(self, side: str) -> str:
        out = _run(self.ip, '-n', self.ns[side], '-j', 'link', 'show', 'dev', self.veth[side]).stdout
        return json.loads(out)[0].get('operstate', '')

    def links(self, side: str) -> list[str]:
        """Names of all network interfaces inside the namespace of ``side``."""
        out = _run(self.ip, '-n', self.ns[side], '-j', 'link', 'show').stdout
        return sorted(link['ifname'] for link in json.loads(out))

    def routes(self, side: str) -> list[str]:
        """Every IPv4 route of every table inside the namespace (``ip route show table all``)."""
        out = _run(self.ip, '-n', self.ns[side], '-4', 'route', 'show', 'table', 'all').stdout
        return [ln.strip() for ln in out.splitlines() if ln.strip()]

    def netns_id(self, side: str) -> tuple[int, int]:
        """(device, inode) of the namespace: equal to ``os.stat(f'/proc/{pid}/ns/net')`` of a process inside."""
        st = os.stat(NETNS_DIR / self.ns[side])
        return st.st_dev, st.st_ino


def process_netns(pid: int) -> tuple[int, int]:
    st = os.stat(f'/proc/{pid}/ns/net')
    return st.st_dev, st.st_ino


def remove_stale(ip: str | None = None) -> list[str]:
    """Delete namespaces of this helper whose creating process is gone. Returns the names removed."""
    ip = ip or find_ip()
    removed = []
    if ip is None or not NETNS_DIR.is_dir():
        return removed
    for entry in NETNS_DIR.iterdir():
        name = entry.name
        if not name.startswith(PREFIX) or 'x' not in name:
            continue
        pid = name[len(PREFIX):].split('x', 1)[0]
        if pid.isdigit() and not Path(f'/proc/{pid}').exists():
            if _run(ip, 'netns', 'del', name, check=False).returncode == 0:
                removed.append(name)
    return removed


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('command', choices=('check', 'cleanup'),
                   help='check: create and remove a pair, print its layout; cleanup: remove pairs of dead runs')
    args = p.parse_args(argv)
    if args.command == 'cleanup':
        print('\n'.join(remove_stale()) or 'nothing to remove')
        return 0
    try:
        pair = HostPair.create()
    except Unavailable as exc:
        print(f'unavailable: {exc}', file=sys.stderr)
        return 1
    try:
        for side in ('a', 'b'):
            print(f'{pair.ns[side]}: links {pair.links(side)}, routes {pair.routes(side)}, {pair.counters(side)}')
    finally:
        errors = pair.close()
    print('removed' if not errors else f'cleanup failed: {errors}')
    return 1 if errors else 0


if __name__ == '__main__':
    sys.exit(main())
