"""The ``hil`` command line: one sub-command per module in :mod:`hil.commands`.

Human text goes to stderr; ``--json`` prints one JSON object on stdout. Bad input (arguments,
configuration, files) ends with one line on stderr and exit status 2.
"""

from __future__ import annotations

# First of all, before any other import: from here on SIGINT/SIGTERM end the process with one
# line and 130/143, even while this module and those main() loads (numpy, python-can, mcap)
# still load.
from .rt.signals import exit_on_signals

exit_on_signals("hil")

import argparse  # noqa: E402
import importlib  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from keyword import iskeyword  # noqa: E402
from typing import NoReturn  # noqa: E402

from . import __version__  # noqa: E402
from .rt.signals import Interrupted, raise_on_signals, signal_name  # noqa: E402

# Sub-command name -> module under hil.commands providing add_arguments(parser) and run(args).
COMMANDS = {
    "sim": "Offline closed loop of a case: no bus, no clock.",
    "sweep": "Sensitivity studies: many variants of a case as one vectorised batch.",
    "plant": "Simulated robot on a bus: emulated wheel drivers and the robot's dynamics.",
    "drive": "Real-time controller on a bus: arm the drivers, run the plan, disarm.",
    "demo": "Plant and drive at once, on vcan0 if present, else an in-process virtual bus.",
    "probe": "Listen to a bus and report the drivers on it, without sending anything.",
    "report": "Measures, loop timing, bus traffic and events of a session log (MCAP).",
    "export": "The CAN frames of a session log as .blf, .asc, .log, .csv, ... (python-can).",
    "import": "A CAN log (.blf, .asc, .log, .csv, ...) as a session log of frames.",
    "repair": "Rewrite a session log left unfinished (a killed process) as a valid MCAP file.",
    "replay": "The frames of a session log back onto a bus, on their original timing.",
    "identify": "The robot's mass, inertia, CM offset and friction from a log of a run.",
}


class Parser(argparse.ArgumentParser):
    """Argument errors as every other bad input: one line, exit status 2 (``-h`` for usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} -h)\n")


POSITIVE = ("speed", "bitrate", "min_wheel_speed")
"""Options whose number is a rate or a factor: zero or negative means nothing."""


def _check_numbers(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """No option takes a non-finite number; a duration (metavar SECONDS) is never negative;
    a rate or factor (POSITIVE) is above zero."""
    for action in parser._actions:
        value = getattr(args, action.dest, None)
        if action.type is not float or not isinstance(value, float):
            continue
        option = action.option_strings[-1] if action.option_strings else action.dest
        if not math.isfinite(value):
            parser.error(f"argument {option}: must be a finite number, got {value}")
        if action.metavar == "SECONDS" and value < 0:
            parser.error(f"argument {option}: must be >= 0 seconds, got {value:g}")
        if action.dest in POSITIVE and value <= 0:
            parser.error(f"argument {option}: must be > 0, got {value:g}")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="hil",
        description="Hardware-in-the-loop motor bridge for differential-drive robots.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                parser_class=Parser)
    for name, summary in COMMANDS.items():
        # A sub-command named by a keyword lives in NAME_.py (hil.commands.import_).
        module = importlib.import_module(f"hil.commands.{name}{'_' if iskeyword(name) else ''}")
        p = sub.add_parser(name, help=summary, description=summary)
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    name = "hil"
    input_errors: tuple[type[BaseException], ...] = ()  # none until they are loaded
    try:
        # From here a signal raises Interrupted: the command's clean-up runs, then one line.
        raise_on_signals()
        from .errors import INPUT_ERRORS

        input_errors = INPUT_ERRORS
        parser = build_parser()
        args = parser.parse_args(argv)
        name = f"hil {args.command}"
        _check_numbers(args._parser, args)
        return int(args._run(args) or 0)
    except input_errors as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"{name}: interrupted ({signal_name(e.signum)})", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
