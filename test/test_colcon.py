"""The package builds with colcon (ament_python) in a fresh workspace and its nodes run there."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(sys.executable).parent.parent


def _tracked_files():
    out = subprocess.run(['git', 'ls-files'], cwd=ROOT, capture_output=True, text=True)
    return out.stdout.split() if out.returncode == 0 else []


def _share_numba_cache(prefix: Path) -> None:
    """Give the installed model the kernels ``make setup`` compiled for this tree.

    numba keeps them in ``__pycache__`` beside the source and takes them for a file of the same
    modification time and size, which the copies above and the install keep. Without them the
    node compiles the kernels first (15 s idle, 40 s in a loaded test run), which says nothing
    about the layout; with none compiled here yet it still does.
    """
    cache = ROOT / 'virtual_patient' / '__pycache__'
    installed, = prefix.glob('lib/python3*/site-packages/virtual_patient')
    (installed / '__pycache__').mkdir(exist_ok=True)
    for path in cache.glob('*.nb[ic]'):
        shutil.copy2(path, installed / '__pycache__' / path.name)


@pytest.mark.skipif(shutil.which('colcon', path=str(VENV / 'bin')) is None,
                    reason='colcon is not installed in this venv')
def test_colcon_build_and_ros2_run_layout(tmp_path, ros_domain):
    """colcon build gives install/<pkg>/lib/<pkg>/<node> and the node runs from there."""
    src = tmp_path / 'ws' / 'src' / 't1d_exercise_ap'
    files = _tracked_files() or [str(p.relative_to(ROOT)) for p in ROOT.rglob('*')
                                 if p.is_file() and '.venv' not in p.parts]
    for name in files:
        target = src / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    # AMENT_PREFIX_PATH: the pip-installed ROS packages live in the venv (ROS_NOTES.md).
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), ROS_DOMAIN_ID=str(ros_domain),
               PATH=f'{VENV / "bin"}:{os.environ["PATH"]}')
    ws = tmp_path / 'ws'
    build = subprocess.run(['colcon', 'build', '--base-paths', 'src'], cwd=ws, env=env,
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    _share_numba_cache(ws / 'install' / 't1d_exercise_ap')
    lib = ws / 'install' / 't1d_exercise_ap' / 'lib' / 't1d_exercise_ap'
    assert {'virtual_patient', 'hr_publisher', 'ap_controller', 'recorder'} <= {
        p.name for p in lib.iterdir()}
    share = ws / 'install' / 't1d_exercise_ap' / 'share'
    assert (share / 't1d_exercise_ap' / 'package.xml').exists()
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 't1d_exercise_ap').exists()
    script = (f'. {ws}/install/setup.bash && cd / && python -c "import virtual_patient, sys; '
              f'sys.exit(0 if virtual_patient.__file__.startswith(\'{ws}\') else 1)" && '
              f'{lib}/virtual_patient --ros-args -p duration_min:=5 '
              '-p lockstep_wait_hr:=false -p lockstep_wait_controller:=false')
    run = subprocess.run(['bash', '-c', script], env=env, capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert 'done at minute 5' in run.stdout + run.stderr
