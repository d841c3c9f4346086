"""Middleware set-up of the anc_suite processes: the package's Fast DDS profiles.

:func:`use_package_profile` runs before ``rclpy.init`` in every console script (``run_node``) and
keeps the process off Fast DDS's shared-memory (SHM) transport, in every discovery range. A
process SIGKILLed while one of its threads held the mutex of a SHM port (the receiving process's
listener takes its own port's mutex several times per message; a sender takes the receiver's port
mutex for every push) leaves that mutex locked; every later send to the port then blocks the
sending thread for boost's 1 s lock timeout, again and again, until Fast DDS marks the port dead
and regenerates it. The plant's single executor thread published nothing for 3-4 s (more than 6 s
in CI) after its controller was killed.

Discovery is never narrowed: the processes find each other, and any default-configured
participant, in the range the user chose. By ``ROS_AUTOMATIC_DISCOVERY_RANGE``:

* unset, ``SUBNET`` or ``SYSTEM_DEFAULT`` (with or without ``ROS_STATIC_PEERS``):
  ``config/fastdds_profile.xml`` — UDPv4 is the only transport; locators, multicast discovery and
  initial peers stay what Fast DDS and rmw_fastrtps make them.
* ``LOCALHOST`` without static peers: rmw_fastrtps would add a SHM transport of its own, so the
  range becomes ``SYSTEM_DEFAULT`` and ``config/fastdds_localhost.xml`` gives what rmw_fastrtps
  configures for LOCALHOST — unicast discovery to 127.0.0.1 (32 participant slots), no
  multicast — on UDPv4 only.
* ``LOCALHOST`` with ``ROS_STATIC_PEERS``: rmw_fastrtps configures the transports itself;
  ``config/fastdds_udp_receive.xml`` makes the process *receive* on UDPv4 only (it owns no SHM
  port, so no peer can block on it when it dies).
* ``OFF``: no discovery at all; the profile of the first case.

(``ROS_LOCALHOST_ONLY`` is gone from rcl in this ROS 2 release and changes nothing.)

Nothing is changed when the user configured the middleware: a profile file of their own
(``FASTDDS_DEFAULT_PROFILES_FILE``, the deprecated ``FASTRTPS_DEFAULT_PROFILES_FILE``),
``RMW_FASTRTPS_USE_QOS_FROM_XML``, or an RMW other than rmw_fastrtps. ``ANC_FASTDDS_PROFILE=0``
turns the package profiles off (to compare).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

__all__ = ['LOCALHOST_PROFILE', 'PROFILE', 'RECEIVE_PROFILE', 'USER_SETTINGS', 'profile_for',
           'profile_path', 'use_package_profile']

#: UDPv4 as the only transport, discovery left alone (SUBNET, SYSTEM_DEFAULT, OFF)
PROFILE = 'fastdds_profile.xml'
#: rmw_fastrtps's LOCALHOST discovery on UDPv4 only, no shared memory (with range SYSTEM_DEFAULT)
LOCALHOST_PROFILE = 'fastdds_localhost.xml'
#: receive on UDPv4 only (LOCALHOST with static peers)
RECEIVE_PROFILE = 'fastdds_udp_receive.xml'
#: environment variables by which a user configures Fast DDS (the package profiles then stay out)
USER_SETTINGS = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                 'RMW_FASTRTPS_USE_QOS_FROM_XML')


def profile_path(name: str = PROFILE) -> Path | None:
    """Profile ``name`` next to the experiment files (source tree or ``share/anc_suite/config``)."""
    from anc_compose.experiment import config_dir

    candidates = [Path(__file__).resolve().parent.parent / 'config' / name]
    try:
        candidates.insert(0, config_dir() / name)
    except FileNotFoundError:
        pass
    for path in candidates:
        if path.is_file():
            return path
    return None


def profile_for(environ: MutableMapping[str, str]) -> tuple[str, str | None]:
    """The package profile for the discovery settings in ``environ``, and the discovery range to
    set with it (None: leave the range as it is).

    A range value rcl does not know counts as LOCALHOST, as rcl takes it.
    """
    rng = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip()
    if rng not in ('', 'SUBNET', 'SYSTEM_DEFAULT', 'OFF'):
        rng = 'LOCALHOST'
    if rng == 'LOCALHOST' and environ.get('ROS_STATIC_PEERS', '').strip():
        return RECEIVE_PROFILE, None
    if rng == 'LOCALHOST':
        return LOCALHOST_PROFILE, 'SYSTEM_DEFAULT'
    return PROFILE, None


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
    name, new_range = profile_for(env)
    path = profile_path(name)
    if path is None:
        return None
    if new_range is not None:
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = new_range
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    return str(path)
