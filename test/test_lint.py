"""The ament linters, as ROS 2 packages run them (flake8 and pep257; ament_copyright is not on
PyPI, so the MIT notice is checked by hand in package.xml and data/)."""

from pathlib import Path

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ['t1d_common', 't1d_ros', 'virtual_patient', 'hr_publisher', 'ap_controller',
            't1d_ap']


def test_flake8():
    """Run ament_flake8 (99 columns, single quotes, import order) over all Python code."""
    paths = [str(ROOT / p) for p in PACKAGES + ['test', 'bench', 'tools', 'setup.py']]
    rc, errors = flake8_main(argv=paths)
    assert rc == 0, f'{len(errors)} flake8 error(s):\n' + '\n'.join(errors)


def test_pep257():
    """Run ament_pep257 over the packages and the tests' scripts: numpydoc (units in every
    parameter), as in python-control; magic methods may go without a docstring."""
    rc = pep257_main(argv=['--convention', 'numpy', '--add-ignore', 'D105', '--']
                     + [str(ROOT / p) for p in PACKAGES + ['test/scripts']])
    assert rc == 0, 'pep257 errors (see output above)'
