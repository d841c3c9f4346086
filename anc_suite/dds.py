"""Middleware set-up of the anc_suite processes: the package's Fast DDS profiles (issue 7).

:func:`use_package_profile` runs before ``rclpy.init`` in every console script (``run_node``) and
keeps the process off Fast DDS's shared-memory (SHM) transport. A process SIGKILLed while one of
its threads held the mutex of a SHM port (the receiving process's listener takes its own port's
mutex several times per message; a sender takes the receiver's port mutex for every push) leaves
that mutex locked; every later send to the port then blocks the sending thread for boost's 1 s
lock timeout, again and again, until Fast DDS marks the port dead and regenerates it. The plant's
single executor thread published nothing for 3-4 s (4 of 11 runs; more than 6 s in CI) after its
controller was killed.

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the test suite's setting, no ``ROS_STATIC_PEERS``):
  rmw_fastrtps would add a SHM transport of its own, so the range becomes ``SYSTEM_DEFAULT`` and
  ``config/fastdds_localhost.xml`` gives what rmw_fastrtps configures for LOCALHOST — unicast
  discovery to 127.0.0.1 (32 participant slots), no multicast — on UDPv4 only: no SHM at all.
* any other range (or LOCALHOST with static peers, or ``ROS_LOCALHOST_ONLY=1``):
  ``config/fastdds_profile.xml`` makes the process *receive* on UDPv4 only (it owns no SHM port,
  so no peer can block on it when it dies); the range is left alone.

Nothing is changed when the user configured the middleware: a profile file of their own
(``FASTDDS_DEFAULT_PROFILES_FILE``, the deprecated ``FASTRTPS_DEFAULT_PROFILES_FILE``),
``RMW_FASTRTPS_USE_QOS_FROM_XML``, or an RMW other than rmw_fastrtps. ``ANC_FASTDDS_PROFILE=0``
turns the package profiles off (to compare).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

__all__ = ['LOCALHOST_PROFILE', 'PROFILE', 'USER_SETTINGS', 'profile_path', 'use_package_profile']

#: receive on UDPv4 only (any discovery range)
PROFILE = 'fastdds_profile.xml'
#: rmw_fastrtps's LOCALHOST discovery on UDPv4 only, no shared memory (with range SYSTEM_DEFAULT)
LOCALHOST_PROFILE = 'fastdds_localhost.xml'
#: environment variables by which a user configures Fast DDS (the package profiles then stay out)
USER_SETTINGS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                 'RMW_FASTRTPS_USE_QOS_FROM_XML')


def profile_path(name: str = PROFILE) -> Path | None:
    """Profile ``name`` next to the experiment files (source tree or ``share/anc_suite/config``)."""
    from anc_control.experiment import config_dir

    candidates = [Path(__file__).resolve().parent.parent / 'config' / name]
    try:
        candidates.insert(0, config_dir() / name)
    except FileNotFoundError:
        pass
    for path in candidates:
        if path.is_file():
            return path
    return None


def use_package_profile(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Select the package's Fast DDS profile for this process (call before ``rclpy.init``).

    Returns the profile path set, or None when nothing was changed (the user's own middleware
    configuration, another RMW, ``ANC_FASTDDS_PROFILE=0``, or the files are not installed).
    """
    env = os.environ if environ is None else environ
    if env.get('ANC_FASTDDS_PROFILE', '1').strip().lower() in ('0', 'false', 'no', 'off'):
        return None
    if any(env.get(name) for name in USER_SETTINGS):
        return None
    rmw = env.get('RMW_IMPLEMENTATION', '').strip()
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return None
    localhost = (env.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() == 'LOCALHOST'
                 and not env.get('ROS_STATIC_PEERS', '').strip()
                 and env.get('ROS_LOCALHOST_ONLY', '').strip() != '1')
    path = profile_path(LOCALHOST_PROFILE if localhost else PROFILE)
    if path is None:
        return None
    if localhost:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    return str(path)
