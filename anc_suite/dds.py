"""Middleware set-up of the anc_suite processes: the package's Fast DDS profile (issue 7).

:func:`use_package_profile` runs before ``rclpy.init`` in every console script (``run_node``). It
points ``FASTDDS_DEFAULT_PROFILES_FILE`` at ``config/fastdds_profile.xml``, whose default
participant profile receives on UDPv4 only: no anc_suite process owns a Fast DDS shared-memory
port. A process SIGKILLed while it held the mutex of its own shared-memory port (its listener
takes it several times per message) leaves that mutex locked, and every send of a peer to the port
then blocks its publishing thread for boost's 1 s lock timeout until Fast DDS regenerates the
port: the plant published nothing for 3 s (more than 6 s in CI) after its controller was killed.

Nothing is changed when the user configured the middleware: a profile file of their own
(``FASTDDS_DEFAULT_PROFILES_FILE``, the deprecated ``FASTRTPS_DEFAULT_PROFILES_FILE``),
``RMW_FASTRTPS_USE_QOS_FROM_XML``, or an RMW other than rmw_fastrtps. ``ANC_FASTDDS_PROFILE=0``
turns the package profile off (to compare).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

__all__ = ['PROFILE_NAME', 'USER_SETTINGS', 'profile_path', 'use_package_profile']

PROFILE_NAME = 'fastdds_profile.xml'
#: environment variables by which a user configures Fast DDS (the package profile then stays out)
USER_SETTINGS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                 'RMW_FASTRTPS_USE_QOS_FROM_XML')


def profile_path() -> Path | None:
    """``fastdds_profile.xml`` next to the experiment files (source tree or ``share/anc_suite``)."""
    from anc_control.experiment import config_dir

    candidates = [Path(__file__).resolve().parent.parent / 'config' / PROFILE_NAME]
    try:
        candidates.insert(0, config_dir() / PROFILE_NAME)
    except FileNotFoundError:
        pass
    for path in candidates:
        if path.is_file():
            return path
    return None


def use_package_profile(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Select the package's Fast DDS profile for this process (call before ``rclpy.init``).

    Returns the profile path set, or None when nothing was changed (the user's own middleware
    configuration, another RMW, ``ANC_FASTDDS_PROFILE=0``, or the file is not installed).
    """
    env = os.environ if environ is None else environ
    if env.get('ANC_FASTDDS_PROFILE', '1').strip().lower() in ('0', 'false', 'no', 'off'):
        return None
    if any(env.get(name) for name in USER_SETTINGS):
        return None
    rmw = env.get('RMW_IMPLEMENTATION', '').strip()
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return None
    path = profile_path()
    if path is None:
        return None
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    return str(path)
