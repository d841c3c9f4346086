"""Where the suite's data files are: :func:`config_dir`, the experiment parameter files."""
from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ['config_dir']


def config_dir() -> Path:
    """The directory holding the experiment parameter files.

    ``$ANC_CONFIG_DIR`` if set; else the source tree's ``config/`` (editable install); else the
    installed ``share/anc_suite/config`` (pip or colcon install).
    """
    env = os.environ.get('ANC_CONFIG_DIR')
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent.parent / 'config'
    if (here / 'isolator.yaml').is_file():
        return here
    for prefix in (sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        cand = Path(prefix) / 'share' / 'anc_suite' / 'config'
        if (cand / 'isolator.yaml').is_file():
            return cand
    raise FileNotFoundError('cannot find the anc_suite config directory (set ANC_CONFIG_DIR)')
