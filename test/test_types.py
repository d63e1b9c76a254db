"""Static types: mypy checks the ROS-free cores (its settings: setup.cfg ``[mypy]``)."""

import configparser
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def test_cores_type_check():
    """``python -m mypy`` finds no error in the modules setup.cfg names (cache out of tree)."""
    env = dict(os.environ, MYPY_CACHE_DIR=os.environ.get(
        'MYPY_CACHE_DIR', str(Path(os.environ.get('TMPDIR', '/tmp')) / 't1d_ap_mypy_cache')))
    done = subprocess.run([sys.executable, '-m', 'mypy'], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=540)
    assert done.returncode == 0, done.stdout + done.stderr
    assert 'Success: no issues found' in done.stdout


def test_no_module_exempt():
    """No section of setup.cfg silences a checked module's errors (``ignore_errors``)."""
    config = configparser.ConfigParser()
    config.read(ROOT / 'setup.cfg')
    exempt = [name for name in config.sections() if name.startswith('mypy')
              and config.getboolean(name, 'ignore_errors', fallback=False)]
    assert exempt == []
