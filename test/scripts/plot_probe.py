"""Draw a population figure to OUT.png; print whether matplotlib.pyplot got loaded.

Usage: ``plot_probe.py OUT.png``. Prints ``True`` or ``False``. Used by test_plots.py (run
without a display and with ``MPLBACKEND=TkAgg``, which fails if pyplot is used).
"""

import sys

import numpy as np

from t1d_ap.plots import population_figure


def main(argv) -> None:
    """Draw and report (see the module docstring)."""
    population_figure(argv[1], np.arange(10.0), np.ones((3, 10)), 'y')
    print('matplotlib.pyplot' in sys.modules)


if __name__ == '__main__':
    main(sys.argv)
