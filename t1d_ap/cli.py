"""``t1d-ap``: the command line. Each subcommand is argparse glue over a typed worker.

User errors (unknown patient, malformed input, bad data) end with one line on stderr naming the
problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

EXIT_USAGE = 2


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


#: Subcommand -> module. Modules keep heavy imports (rclpy, matplotlib) inside run().
COMMANDS = {
    'simulate': 't1d_ap.simulate_cmd',
    'trial': 't1d_ap.trial_cmd',
    'identify': 't1d_ap.identify_cmd',
    'replay': 't1d_ap.replay_cmd',
    'import-csv': 't1d_ap.import_csv_cmd',
    'paper': 't1d_ap.paper_cmd',
    'report': 't1d_ap.report_cmd',
    'repair': 't1d_ap.repair_cmd',
    'params': 't1d_ap.params_cmd',
}


def _modules():
    modules = {}
    for name, path in COMMANDS.items():
        try:
            modules[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:
                raise
    return modules


def build_parser(commands) -> argparse.ArgumentParser:
    """Return the ``t1d-ap`` parser with one subparser per command module."""
    parser = argparse.ArgumentParser(
        prog='t1d-ap',
        description='In-silico artificial-pancreas trials with exercise (UVA/Padova + heart '
                    'rate), as ROS 2 nodes or as a batch simulator.')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name, module in commands.items():
        p = sub.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(p)
        p.set_defaults(run=module.run)
    return parser


def main(argv=None) -> int:
    """Run ``t1d-ap``; return the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    # Before any subcommand's rclpy.init (replay, trial's graph probe): loopback discovery.
    from t1d_ros.environment import use_project_dds
    use_project_dds()
    parser = build_parser(_modules())
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:  # e.g. `t1d-ap simulate | head`
        sys.stderr.close()
        return 0
    except (CliError, ValueError, OSError) as exc:
        if os.environ.get('T1D_AP_DEBUG'):
            raise
        print(f't1d-ap {args.command}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f't1d-ap {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
