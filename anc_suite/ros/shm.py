"""Fast DDS shared-memory files in /dev/shm: find them, and remove what killed processes left.

A Fast DDS participant keeps a segment (``fastdds_<id>``) plus lock and mutex companions
(``…_el``, ``sem.…_mutex``) and port files (``fastdds_port<N>``). A process killed with SIGKILL
cannot remove them; its peers keep the segment mapped until they exit. Tests and benchmarks
snapshot the files before they start processes and afterwards remove only the new ones that no
live process uses (neither the file nor the segment it belongs to).
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ['SHM', 'PREFIXES', 'shm_files', 'shm_in_use', 'shm_used_by', 'segment_base', 'clean_shm']

SHM = Path('/dev/shm')
PREFIXES = ('fastdds', 'fastrtps', 'sem.fastdds', 'sem.fastrtps')


def shm_files() -> set[str]:
    """Names of the Fast DDS files currently in /dev/shm."""
    try:
        return {p.name for p in SHM.iterdir() if p.name.startswith(PREFIXES)}
    except OSError:
        return set()


def shm_in_use(ignore_pids=()) -> set[str]:
    """Names of /dev/shm files that a live process (other than ``ignore_pids``) maps or holds open."""
    skip = {str(p) for p in ignore_pids}
    used: set[str] = set()
    for proc in Path('/proc').iterdir():
        if not proc.name.isdigit() or proc.name in skip:
            continue
        try:
            used |= shm_used_by(int(proc.name))
        except OSError:
            continue
    return used


def shm_used_by(pid: int) -> set[str]:
    """Names of the /dev/shm files process ``pid`` maps or holds open (OSError if it is gone)."""
    proc = Path('/proc') / str(pid)
    used: set[str] = set()
    with open(proc / 'maps', encoding='utf-8', errors='replace') as fh:
        for line in fh:
            if '/dev/shm/' in line:
                used.add(line.rsplit('/dev/shm/', 1)[1].split(' ')[0].strip())
    for fd in (proc / 'fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('/dev/shm/'):
            used.add(target[len('/dev/shm/'):])
    return used


def segment_base(name: str) -> str:
    """The segment a companion file belongs to (``X_el`` → ``X``, ``sem.X_mutex`` → ``X``)."""
    if name.startswith('sem.'):
        name = name[4:]
    for suffix in ('_mutex', '_el', '_sl'):
        if name.endswith(suffix):
            name = name[:-len(suffix)]
    return name


def clean_shm(before: set[str], ignore_pids=()) -> list[str]:
    """Remove the Fast DDS files that appeared since ``before`` and that no live process uses —
    neither the file nor its segment (companions of a live segment stay). Returns their names."""
    new = shm_files() - before
    if not new:
        return []
    used = shm_in_use(ignore_pids)
    used_bases = {segment_base(u) for u in used}
    removed = []
    for name in sorted(new):
        if name in used or segment_base(name) in used_bases:
            continue
        try:
            (SHM / name).unlink()
            removed.append(name)
        except OSError:
            pass
    return removed
