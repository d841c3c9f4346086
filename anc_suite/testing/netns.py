"""Test hosts on one machine: two Linux network namespaces joined by a veth pair.

:class:`TwoHosts` makes them (as root, with iproute2's ``ip``), runs commands on either "host"
with ``ip netns exec``, takes the link down and up, and removes the namespaces in
:meth:`TwoHosts.close` — also those a killed test session left (:func:`sweep_stale`). The
addresses live only inside the two namespaces: nothing is sent anywhere else. Multicast is routed
over the link, so ROS 2's default discovery works between the hosts as on a real subnet.
"""
from __future__ import annotations

import os
import random
import shutil
import subprocess
from pathlib import Path

__all__ = ['PREFIX', 'TwoHosts', 'ip_command', 'netns_skip_reason', 'sweep_stale']

#: name prefix of the namespaces made here: ``ancnet<pid>_<hex>_a`` / ``_b``
PREFIX = 'ancnet'
_NETNS_DIR = Path('/run/netns')


def ip_command() -> str | None:
    """Path of iproute2's ``ip``, or None."""
    return shutil.which('ip') or next((p for p in ('/usr/sbin/ip', '/sbin/ip')
                                       if os.path.exists(p)), None)


def netns_skip_reason() -> str | None:
    """Why two test hosts cannot be made here (no root, no ``ip``), or None."""
    if os.geteuid() != 0:
        return 'two-host tests make network namespaces, which needs root (CI runs as root)'
    if ip_command() is None:
        return "two-host tests need iproute2's 'ip' command"
    return None


def _run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([ip_command() or 'ip', *args], capture_output=True, text=True,
                          timeout=20)
    if check and proc.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)}: {proc.stderr.strip() or proc.returncode}')
    return proc


def sweep_stale() -> list[str]:
    """Remove the namespaces of this module whose creating process is gone; returns their
    names."""
    removed = []
    names = sorted(p.name for p in _NETNS_DIR.iterdir()) if _NETNS_DIR.is_dir() else []
    for name in names:
        if not name.startswith(PREFIX):
            continue
        pid = name[len(PREFIX):].split('_', 1)[0]
        if pid.isdigit() and Path(f'/proc/{pid}').exists():
            continue
        if _run('netns', 'delete', name, check=False).returncode == 0:
            removed.append(name)
    return removed


class TwoHosts:
    """Hosts ``a`` and ``b``: namespaces with loopback and one veth end each, addresses
    ``10.<x>.<y>.1/24`` and ``.2/24``, multicast routed over the link."""

    def __init__(self):
        reason = netns_skip_reason()
        if reason is not None:
            raise RuntimeError(reason)
        sweep_stale()
        tag = f'{PREFIX}{os.getpid()}_{random.SystemRandom().randrange(16**4):04x}'
        self.names = {'a': f'{tag}_a', 'b': f'{tag}_b'}
        self.links = {'a': f'veth{tag[-4:]}a', 'b': f'veth{tag[-4:]}b'}
        x, y = random.SystemRandom().randrange(200, 250), random.SystemRandom().randrange(1, 250)
        self.addresses = {'a': f'10.{x}.{y}.1', 'b': f'10.{x}.{y}.2'}
        self._made: list[str] = []
        try:
            for side in 'ab':
                _run('netns', 'add', self.names[side])
                self._made.append(self.names[side])
            _run('link', 'add', self.links['a'], 'netns', self.names['a'], 'type', 'veth',
                 'peer', 'name', self.links['b'], 'netns', self.names['b'])
            for side in 'ab':
                ns = self.names[side]
                _run('-n', ns, 'link', 'set', 'lo', 'up')
                _run('-n', ns, 'addr', 'add', f'{self.addresses[side]}/24', 'dev', self.links[side])
                _run('-n', ns, 'link', 'set', self.links[side], 'up', 'multicast', 'on')
                _run('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', self.links[side])
        except Exception:
            self.close()
            raise

    def prefix(self, side: str) -> list[str]:
        """The command prefix that runs a program on host ``side``."""
        return [ip_command() or 'ip', 'netns', 'exec', self.names[side]]

    def popen(self, side: str, args, **kwargs) -> subprocess.Popen:
        """Start ``args`` on host ``side`` (``ip netns exec`` execs it: the pid is the
        program's)."""
        return subprocess.Popen([*self.prefix(side), *args], **kwargs)

    def link(self, up: bool) -> None:
        """Take the link between the hosts down (both ends) or bring it back up."""
        for side in 'ab':
            _run('-n', self.names[side], 'link', 'set', self.links[side], 'up' if up else 'down')
        if up:
            for side in 'ab':     # a link taken down loses its routes
                _run('-n', self.names[side], 'route', 'replace', '224.0.0.0/4', 'dev',
                     self.links[side])

    def close(self) -> None:
        for name in reversed(self._made):
            _run('netns', 'delete', name, check=False)
        self._made.clear()

    def __enter__(self) -> TwoHosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
