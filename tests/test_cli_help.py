"""The ``--help`` pages of every ``hierloc`` command: a description, help for every argument,
example command lines that parse, and ``hierloc SUB --help`` through a real process.

The parser is walked through its ``argparse._SubParsersAction`` objects, recursively, so a
command or an argument added later without help fails here.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys

import pytest

from hierloc.cli import _Parser, build_parser

SKIPPED = (argparse._HelpAction, argparse._VersionAction)


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """``(path, parser)`` of every sub-command below ``parser``, depth first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield path + (name,), sub
                yield from _walk(sub, path + (name,))


def _problems(parser: argparse.ArgumentParser, name: str) -> list[str]:
    """What the help page of ``parser`` (the command ``name``) lacks; empty when complete."""
    out = []
    if not (parser.description or "").strip():
        out.append(f"{name}: no description")
    for action in parser._actions:
        if isinstance(action, SKIPPED):
            continue
        what = "/".join(action.option_strings) or action.dest
        if not (action.help or "").strip() or action.help == argparse.SUPPRESS:
            out.append(f"{name}: argument {what} has no help")
        if isinstance(action, argparse._SubParsersAction):
            listed = {a.dest: a.help for a in action._choices_actions}
            for sub in action.choices:
                if not (listed.get(sub) or "").strip():
                    out.append(f"{name}: sub-command {sub} has no help= in the list")
    lines = [ln.strip() for ln in (parser.epilog or "").splitlines()]
    if not any(ln == name or ln.startswith(name + " ") for ln in lines):
        out.append(f"{name}: no example line starting with {name!r} in the epilog")
    return out


def _examples(parser: argparse.ArgumentParser) -> list[list[str]]:
    """The example command lines of an epilog as argument lists (continuation lines joined,
    a shell redirection dropped)."""
    text = (parser.epilog or "").replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("hierloc "):
            argv = shlex.split(line.split(">")[0])
            out.append(argv[1:])
    return out


COMMANDS = list(_walk(build_parser()))
IDS = [" ".join(path) for path, _ in COMMANDS]


def _norm(text: str) -> str:
    return " ".join(text.split())


def test_walk_reaches_every_command():
    assert set(IDS) >= {"check", "simulate", "import-video", "compass", "build", "extend",
                        "info", "plot", "localize", "check-loops", "evaluate",
                        "evaluate occlusion", "evaluate kidnapped", "evaluate layout",
                        "evaluate homing", "demo"}


def test_top_level_page_is_complete():
    assert _problems(build_parser(), "hierloc") == []


@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=IDS)
def test_command_page_is_complete(path, parser):
    assert _problems(parser, "hierloc " + " ".join(path)) == []
    page = parser.format_help()          # every %(default)s and %(prog)s expands
    assert "%(" not in page and "%%" not in page


@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=IDS)
def test_examples_parse_to_their_command(path, parser):
    examples = _examples(parser)
    assert examples
    for argv in examples:
        args = build_parser().parse_args(argv)
        assert args.command == argv[0]
        if path[0] == "evaluate":
            assert args.evaluation == argv[1]
        assert callable(args.func)


def test_checker_catches_an_undocumented_argument():
    p = _Parser(prog="hierloc")
    sub = p.add_subparsers(dest="command", help="the command")
    c = sub.add_parser("thing", help="a thing", description="Does a thing.",
                       epilog="example:\n  hierloc thing A")
    c.add_argument("a", help="the first")
    assert _problems(c, "hierloc thing") == []
    c.add_argument("--new")                                    # added without help
    c2 = sub.add_parser("other", description="Other.", epilog="  hierloc elsewhere")
    assert _problems(c, "hierloc thing") == ["hierloc thing: argument --new has no help"]
    assert "hierloc: sub-command other has no help= in the list" in _problems(p, "hierloc")
    assert _problems(c2, "hierloc other") == [
        "hierloc other: no example line starting with 'hierloc other' in the epilog"]


def _run_help(*argv: str) -> str:
    env = {**os.environ, "COLUMNS": "1000", "PYTHONIOENCODING": "utf-8"}
    proc = subprocess.run([sys.executable, "-m", "hierloc.cli", *argv, "--help"],
                          capture_output=True, text=True, encoding="utf-8", env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    return proc.stdout


@pytest.mark.parametrize(("argv", "arg"), [
    (("simulate",), "out"),
    (("build",), "--online"),
    (("localize",), "--limit"),
    (("evaluate", "occlusion"), "--stride"),
])
def test_help_through_a_process(argv, arg):
    parser = dict(COMMANDS)[argv]
    action = next(a for a in parser._actions if arg in (a.dest, *a.option_strings))
    out = _run_help(*argv)
    page = _norm(out)
    assert page.startswith(f"usage: hierloc {' '.join(argv)} ")
    assert _norm(parser.description) in page
    assert _norm(action.help % {"default": action.default}) in page
    assert f"hierloc {' '.join(argv)} " in parser.epilog
    assert any(ln.strip().startswith(f"hierloc {' '.join(argv)} ") for ln in out.splitlines())


def test_top_level_help_lists_every_command():
    page = _norm(_run_help())
    top = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for listed in top._choices_actions:
        assert f"{listed.dest} {_norm(listed.help)}" in page


def test_parser_method_names_are_the_localizers():
    """The method names the parsers offer are the localizer's, and building the parser of a
    command without a model (``check``) imports neither the localization nor the model
    modules (a fresh interpreter: ``hierloc check`` of a bad dataset answers fast)."""
    from hierloc.cli.args import METHODS as cli_methods
    from hierloc.localize.params import METHODS

    assert cli_methods == METHODS
    loc = next(sub for path, sub in _walk(build_parser()) if path == ("localize",))
    method = next(a for a in loc._actions if a.dest == "method")
    assert tuple(method.choices) == METHODS
    code = ("import sys; from hierloc.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.startswith(('hierloc.localize', "
            "'hierloc.hmap', 'hierloc.compass'))))")
    import hierloc

    root = os.path.dirname(os.path.dirname(hierloc.__file__))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": root})
    assert out.stdout.strip() == "[]", out.stdout
