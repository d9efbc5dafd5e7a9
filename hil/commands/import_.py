"""``hil import``: a CAN tool's log (python-can readers) as a session log of frames."""

from __future__ import annotations

import argparse
import contextlib
import os
from pathlib import Path
from typing import Any

import can

from ..config import cut
from ..errors import UsageError
from ..outputs import FORCE_HELP, OutputError, check_outputs, replacing
from ..sessionlog import LogFileError, SessionLog
from .common import emit_json, info
from .logs import MCAP


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", metavar="IN",
                   help="CAN log; its suffix picks the reader "
                        f"({', '.join(sorted(can.io.player.MESSAGE_READERS))}, +.gz)")
    p.add_argument("out", metavar="OUT.mcap", help="session log to write (named .mcap)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.add_argument("--salvage", action="store_true",
                   help="import the frames before the cut of a file that looks cut short "
                        "(refused otherwise)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _looks_cut(reader: Any, size: int) -> str:
    """What says the file was cut short, or "": BLF's header states the file's size and its
    object count when the writer closed it."""
    expected = getattr(reader, "file_size", 0)
    if isinstance(reader, can.BLFReader) and expected and size < expected:
        return (f"cut short: {size} of the {expected} bytes its header gives "
                f"({getattr(reader, 'object_count', '?')} objects)")
    return ""


def run(args: argparse.Namespace) -> int:
    if not os.path.isfile(args.src):
        raise LogFileError(f"{args.src}: no such file")
    check_outputs(args, None, {"": args.out}, ["out"])
    if Path(args.out).suffix.lower() != MCAP:
        # MCAP under a CAN log's name (trace.blf) would pass for the log it is not.
        raise OutputError(f"{args.out}: hil import writes a session log (MCAP): name OUT "
                          f"*{MCAP} (hil export writes CAN logs such as .blf and .asc)")
    # ASC stamps frames relative to its header's start; ask for absolute (Unix) times.
    options = {"relative_timestamp": False} if ".asc" in Path(args.src).suffixes else {}
    try:
        reader = can.LogReader(args.src, **options)
    except OSError as e:
        raise LogFileError(f"{args.src}: cannot read: {e.strerror or e}") from None
    except ValueError as e:  # an unknown suffix
        raise LogFileError(f"{args.src}: {e}") from None
    except Exception as e:  # a reader that cannot parse the file's header
        raise LogFileError(f"{args.src}: cannot parse: {type(e).__name__}: {cut(str(e))}"
                           ) from None
    counts = {"rx": 0, "tx": 0}
    size = os.path.getsize(args.src)
    cut_short = _looks_cut(reader, size)
    if cut_short and not args.salvage:
        with contextlib.suppress(Exception):
            reader.stop()
        raise LogFileError(f"{args.src}: {cut_short}: refused (--salvage imports the frames "
                           "before the cut)")
    try:
        # Written under a temporary name, renamed into place when complete (hil.outputs): a
        # file that cannot be parsed leaves OUT as it was, or absent.
        with reader, replacing(args.out) as tmp:
            log = SessionLog(tmp, {"import": {"source": os.path.abspath(args.src)}},
                             name="hil import", threaded=False)
            try:
                for msg in reader:
                    direction = "rx" if msg.is_rx else "tx"
                    log.log_frame(msg, direction, timestamp=msg.timestamp)
                    counts[direction] += 1
            finally:
                log.close()
            if not counts["rx"] + counts["tx"]:  # before OUT is replaced
                raise LogFileError(f"{args.src}: no CAN frames in it ({size} bytes read): "
                                   "nothing imported")
    except UsageError:
        raise
    except Exception as e:  # the readers raise whatever their parser meets
        raise LogFileError(f"{args.src}: cannot parse: {type(e).__name__}: {cut(str(e))}"
                           ) from None
    total = counts["rx"] + counts["tx"]
    if cut_short:
        info(f"{args.src}: {cut_short}: imported the {total} frames before the cut")
    info(f"{total} frames ({counts['rx']} rx, {counts['tx']} tx) written to {args.out}")
    if args.json:
        emit_json({"src": args.src, "out": args.out, "frames": total, **counts})
    return 0
