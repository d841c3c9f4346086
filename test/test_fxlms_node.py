"""The ``fxlms_controller`` console script (registry ``fxlms``): it starts from ``--ros-args``,
runs a lockstep loop with the plant on ``fxlms/u`` and ``plant/x``, and refuses a bad parameter
with a reason."""
import os
import re
import sys
from pathlib import Path

import pytest

from anc_suite.registry import EXECUTABLES
from anc_suite.testing import (
    console_fixture,  # noqa: F401  (the console fixture)
    find_executable,
)

EXE = 'fxlms_controller'


@pytest.fixture
def fx_console(console, tmp_path, monkeypatch):
    """The console, with ``fxlms_controller`` on PATH: the installed script, or (a venv installed
    before the node existed) the wrapper pip writes for the registry's entry point."""
    try:
        find_executable(EXE)
    except FileNotFoundError:
        module, _, func = EXECUTABLES[EXE].partition(':')
        bin_dir = tmp_path / 'bin'
        bin_dir.mkdir()
        script = bin_dir / EXE
        script.write_text(f'#!{sys.executable}\nimport sys\nfrom {module} import {func}\n'
                          f'sys.exit({func}())\n')
        script.chmod(0o755)
        console.env['PATH'] = f'{bin_dir}{os.pathsep}{console.env.get("PATH", "")}'
        monkeypatch.setenv('PATH', console.env['PATH'])   # find_executable (this process) too
    return console


def test_fxlms_controller_drives_the_plant_and_refuses_a_bad_parameter(fx_console):
    con = fx_console
    n = 300
    cfg = Path(__file__).resolve().parent.parent / 'config' / 'isolator.yaml'
    plant = con.start('plant_simulator', *con.ros_args(f'max_samples:={n}',
                                                      'actuation_topic:=fxlms/u',
                                                      'start_delay_s:=30.0', params_file=cfg))
    fx = con.start(EXE, *con.ros_args(params_file=cfg))
    assert plant.wait(120) == 0, plant.output()[-2000:]
    assert fx.interrupt(20.0) == 0, fx.output()[-2000:]
    m = re.search(r'plant: (\d+) samples, (\d+) timeouts', plant.output())
    assert m and int(m.group(1)) == n and int(m.group(2)) == 0, plant.output()[-2000:]
    assert re.search(rf'fxlms: {n} samples, 0 gaps', fx.output()), fx.output()[-2000:]
    # a bad value at start-up: refused with the reason, non-zero exit
    bad = con.start(EXE, *con.ros_args('mu:=5.0'))
    assert bad.wait(60) != 0
    assert 'mu must be in (0, 2) with normalized' in bad.output(), bad.output()[-2000:]
    bad = con.start(EXE, *con.ros_args('secondary_model:=guess'))
    assert bad.wait(60) != 0
    assert 'secondary_model' in bad.output(), bad.output()[-2000:]
