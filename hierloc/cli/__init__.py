"""The ``hierloc`` command line.

One sub-command per stage of the data flow of Štivec et al. (Sect. 2: compass, aspects,
layouts; Sect. 3.2: localization) and Jogan et al. (Sect. 3: robust, incremental eigenspaces);
README, "Command line".  Each module named in :data:`COMMAND_MODULES` adds its sub-commands with
``register(sub)``; :mod:`hierloc.cli.args` holds the argument types and the output checks,
:mod:`hierloc.cli.common` the summaries that several commands print.  Every sub-command turns a
user error (``HierlocError``/``ValueError``, a missing file, a bad option) into one line on
stderr and exit status 2, with no traceback and nothing half-written (outputs are written
atomically by the library).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from hierloc._util import HierlocError
from hierloc.cli.args import HelpFormatter, check_outputs

__all__ = ["main", "build_parser", "COMMAND_MODULES"]

#: the modules of :mod:`hierloc.cli` whose ``register(sub)`` adds sub-commands, in the order of
#: ``hierloc --help`` (``evaluate`` adds ``hierloc evaluate ...`` and ``demo``)
COMMAND_MODULES = ("data", "importbag", "mapping", "localize", "loops", "trajectory", "evaluate")


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2) and, unless told otherwise,
    :class:`hierloc.cli.args.HelpFormatter` (examples in the epilog kept as written); the
    sub-command parsers are of this class too."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse API
        raise HierlocError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hierloc", description=(
        "Appearance-based localization with a hierarchy of topological maps learned from "
        "panoramic images (Štivec et al.), with the robust and incremental eigenspaces of "
        "Jogan et al.\n\n"
        "A dataset is a folder with frames.csv, an optional dataset.json and the images "
        "(docs/DATASET.md).  A model (.hmap) is learned from a dataset's training frames and "
        "localizes the frames of the same or another run.  Every command has --help with its "
        "arguments and an example.  On bad input a command prints one line 'hierloc: error: "
        "...', exits with status 2 and writes nothing."),
        epilog=("a first run:\n"
                "  hierloc simulate office office-run\n"
                "  hierloc build office-run -o office.hmap\n"
                "  hierloc localize office.hmap office-run -o office-loc.csv\n"
                "  hierloc evaluate occlusion office.hmap office-run -o office-sweep"))
    from hierloc import __version__

    p.add_argument("--version", action="version", version=f"hierloc {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser,
                           help="the command to run; 'hierloc COMMAND --help' describes it")

    for name in COMMAND_MODULES:
        importlib.import_module(f"hierloc.cli.{name}").register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        check_outputs(args)
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader of our output went away (``hierloc info M | head``): not an error of the
        # input; keep Python from complaining again when it flushes stdout at exit
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except (HierlocError, ValueError, OSError) as exc:
        msg = str(exc) if not isinstance(exc, OSError) or not exc.filename else (
            f"{exc.filename}: {exc.strerror}")
        print(f"hierloc: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hierloc: interrupted", file=sys.stderr)
        return 130

