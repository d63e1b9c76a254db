"""Run ``t1d-ap`` in the test's own process: what a subprocess would give, without its start-up.

A subprocess pays for a new interpreter and the subcommand's imports (scipy for ``identify``,
matplotlib for ``report``: 1.5-2 s each); :func:`run_cli` calls :func:`t1d_ap.cli.main` with
the output captured, so a test can call a subcommand many times. Tests that check the console
script itself, or a process's signals and exit, still start it.
"""

from __future__ import annotations

import contextlib
import io
import subprocess


def run_cli(*argv) -> subprocess.CompletedProcess:
    """Return ``t1d-ap ARGV``'s exit status, stdout and stderr, run through ``cli.main``."""
    from t1d_ap import cli
    args = [str(a) for a in argv]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = cli.main(args)
        except SystemExit as exc:   # argparse exits: 2 on a usage error, 0 after --help
            code = exc.code
            status = code if isinstance(code, int) else (0 if code is None else 2)
    return subprocess.CompletedProcess(['t1d-ap', *args], status, out.getvalue(), err.getvalue())
