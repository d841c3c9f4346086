"""The package builds as a ROS 2 ament_python package (SPEC §2) and installs where `ros2 run` looks."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXECUTABLES = ['plant_simulator', 'system_identifier', 'str_controller', 'pdc_controller',
               'fxlms_controller', 'dither_generator', 'bag_recorder', 'audio_io', 'realtime_host',
               'anc']
IGNORE = shutil.ignore_patterns('.venv', '.git', 'build', 'install', 'log', 'results', '__pycache__',
                                '*.egg-info', '.pytest_cache', '.ruff_cache', '.hypothesis')


def _bash(script: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    env.pop('PYTHONPATH', None)
    return subprocess.run(['bash', '-c', script], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if shutil.which('colcon', path=str(Path(sys.executable).parent)) is None:
        pytest.fail('colcon is not installed in the venv (requirements-dev.txt installs it)')
    ws = tmp_path_factory.mktemp('ws')
    shutil.copytree(ROOT, ws / 'src' / 'anc_suite', ignore=IGNORE)
    out = _bash('colcon build --event-handlers console_direct-', ws)
    assert out.returncode == 0, out.stdout + out.stderr
    return ws


def test_executables_installed_where_ros2_run_looks(workspace):
    lib = workspace / 'install' / 'anc_suite' / 'lib' / 'anc_suite'
    for exe in EXECUTABLES:
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe


def test_share_holds_package_xml_and_configs(workspace):
    share = workspace / 'install' / 'anc_suite' / 'share' / 'anc_suite'
    assert (share / 'package.xml').is_file()
    configs = sorted(p.name for p in (share / 'config').glob('*.yaml'))
    assert configs == sorted(p.name for p in (ROOT / 'config').glob('*.yaml'))
    assert {'study.yaml', 'scenarios.yaml'} <= set(configs)


def test_sourced_workspace_runs_installed_executable_and_finds_package(workspace):
    """Source install/setup.bash, start an executable from lib/anc_suite and query the ament index."""
    script = (
        'source install/setup.bash && '
        'install/anc_suite/lib/anc_suite/anc --help >/dev/null && '
        'python -c "'
        'from ament_index_python.packages import get_package_share_directory as g; '
        'import anc_control, anc_compose.experiment as e; '
        "print(g('anc_suite')); print(anc_control.__file__); print(e.config_dir())\""
    )
    out = _bash(script, workspace)
    assert out.returncode == 0, out.stdout + out.stderr
    share, module, config = out.stdout.split()[-3:]
    install = str(workspace / 'install')
    assert share.startswith(install)
    assert module.startswith(install), 'the sourced workspace must shadow the source tree'
    assert Path(config, 'isolator.yaml').is_file()
