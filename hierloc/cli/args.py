"""Converters of command-line option values and the help formatter, shared by every ``hierloc``
command.

Not a method of the papers: the input-checking convention of DESIGN.md (a bad option is one
clear message naming it, exit status 2) and help pages a new user can work from.
"""

from __future__ import annotations

import argparse
import math
import os
import textwrap
from pathlib import Path

from hierloc._util import HierlocError, check_replaceable, parse_size

__all__ = ["HelpFormatter", "METHODS", "int_at_least", "float_above", "check_outputs"]

#: the names of :data:`hierloc.localize.params.METHODS` for the parsers' choices and help,
#: here so that building the parser does not import the localization modules (``hierloc check``
#: of a bad dataset is refused in well under a second); ``tests/test_cli_help.py`` checks that
#: the two agree
METHODS = ("global", "global-robust", "hierarchy", "filter", "spinning")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """argparse help that re-wraps prose but keeps examples as written.

    A description or epilog is split into paragraphs at blank lines; a paragraph with an
    indented line (the example command lines of an epilog) is printed line by line as written,
    any other paragraph is re-wrapped to the terminal width.  Argument help is wrapped as usual;
    defaults appear where a help text names ``%(default)s``.  Prose re-wraps to any terminal
    while a command line broken by the wrapper could not be copied.
    """

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 30,
                 width: int | None = None):
        super().__init__(prog, indent_increment, max_help_position, width)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = textwrap.dedent(text).strip("\n").split("\n\n")
        out = []
        for para in paragraphs:
            lines = para.splitlines()
            if any(line.startswith(" ") for line in lines):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(textwrap.fill(" ".join(para.split()), width, initial_indent=indent,
                                         subsequent_indent=indent))
        return "\n\n".join(out)


def int_at_least(name: str, lo: int):
    """An argparse ``type`` for an integer option ``name`` that must be ``>= lo``."""
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{name} must be >= {lo}, got {v}")
        return v

    return conv


def float_above(name: str, lo: float):
    """An argparse ``type`` for a finite number option ``name`` that must be ``> lo``."""
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (v > lo and math.isfinite(v)):     # inf too: no library takes an endless wait
            raise argparse.ArgumentTypeError(f"{name} must be a finite number > {lo:g}, got "
                                             f"{v:g}")
        return v

    return conv


# the arguments of every command that name what it reads, and what it writes
_INPUT_FILES = ("model", "video", "calibration", "bag")
_INPUT_FOLDERS = ("dataset",)
# outputs that are folders hierloc replaces as a whole (hierloc._util.atomic_dir), by kind;
# replacing an older dataset where a dataset is written is the point
_FOLDER_KINDS = {("out", "simulate"): "dataset", ("out", "import-video"): "dataset",
                 ("out", "import-bag"): "dataset",
                 ("aligned", "compass"): "dataset", ("output", "evaluate"): "evaluation",
                 ("output", "demo"): "demo", ("output", "check-loops"): "loop check"}
_OUTPUTS = (("output", "-o"), ("aligned", "--aligned"), ("trace", "--trace"), ("out", "out"))


def _resolved(p) -> Path:
    return Path(os.path.abspath(os.path.expanduser(os.fspath(p)))).resolve()


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse, before any work, an output path that would destroy an input: one equal to an
    input file (``localize M D -o M``), to a dataset's ``frames.csv`` or ``dataset.json``,
    or a folder that is or holds an input (``evaluate ... -o .`` would replace the folder
    holding ``M``; ``compass D --aligned D`` the dataset it reads), and two outputs of one
    command on one path (``extend M D -o M`` is allowed: the model is read whole first).  An
    output folder that is neither must be one :func:`hierloc._util.atomic_dir` may replace
    (:func:`hierloc._util.check_replaceable`: empty, or a hierloc output of the same kind);
    that is checked here too, so a refusal comes before the work.  Outputs are written
    atomically and replace what is there, so the input would be gone, or the command would
    overwrite its own first output."""
    files = [(n, _resolved(v)) for n in _INPUT_FILES if (v := getattr(args, n, None))]
    folders = [(n, _resolved(v)) for n in _INPUT_FOLDERS if (v := getattr(args, n, None))]
    inputs = files + folders + [(f"{n}'s {f}", d / f) for n, d in folders
                                for f in ("frames.csv", "dataset.json")]
    seen: dict[Path, str] = {}
    # extend reads the whole model before it writes the new one atomically: in place is safe
    in_place = getattr(args, "command", None) == "extend"
    for attr, flag in _OUTPUTS:
        v = getattr(args, attr, None)
        if v is None or not isinstance(v, (str, os.PathLike)):
            continue
        out = _resolved(v)
        for name, q in inputs:
            if in_place and name == "model" and out == q:
                continue
            if out == q or out in q.parents:
                what = "is the input" if out == q else "holds the input"
                where = "" if out == q else f" {q}"
                raise HierlocError(f"{flag}: {v} {what} {name}{where}; writing there would "
                                   "replace it (choose another output path)")
        cwd = _resolved(".")
        if out == cwd or out in cwd.parents:
            raise HierlocError(f"{flag}: {v} is the current folder or holds it; an output "
                               "folder is replaced as a whole (choose a new folder)")
        kind = _FOLDER_KINDS.get((attr, getattr(args, "command", None)))
        if kind is not None and out.is_dir():   # atomic_dir's check at the end, before work
            check_replaceable(out, kind)
        if kind != "dataset" and (out / "frames.csv").is_file():
            raise HierlocError(f"{flag}: {v} is a dataset folder; writing there would replace "
                               "it (choose another output path)")
        if out in seen:
            raise HierlocError(f"{flag}: {v} is also the {seen[out]} output (each output needs "
                               "its own path)")
        seen[out] = flag


def size_arg(text: str) -> tuple[int, int]:
    """argparse type of ``--size HxW``: :func:`hierloc._util.parse_size` with its message."""
    try:
        return parse_size(text, "--size")
    except HierlocError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--size: ")) from None
