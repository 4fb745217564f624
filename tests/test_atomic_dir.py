"""hierloc._util.atomic_dir: an output folder replaces only what hierloc wrote there.

The project standard (nothing half-written, inputs never destroyed): a command writing a folder
(evaluate -o, demo -o, check-loops -o, simulate, import-video, compass --aligned) builds it beside
the target and swaps it in at the end; it may replace an empty folder or an earlier output of
the same kind (the marker file), never a folder of the user's.
"""

from __future__ import annotations

import pytest

from hierloc._util import OUTPUT_MARKER, HierlocError, atomic_dir


def _leftovers(parent, name):
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}."))


def test_new_then_same_kind_is_replaced(tmp_path):
    out = tmp_path / "res"
    with atomic_dir(out, "evaluation") as tmp:
        (tmp / "a.txt").write_text("one")
    assert (out / OUTPUT_MARKER).read_text().strip() == "evaluation"
    with atomic_dir(out, "evaluation") as tmp:
        (tmp / "b.txt").write_text("two")
    assert sorted(p.name for p in out.iterdir()) == sorted([OUTPUT_MARKER, "b.txt"])
    assert _leftovers(tmp_path, "res") == []


def test_empty_folder_is_replaced(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    with atomic_dir(out, "demo") as tmp:
        (tmp / "x").write_text("x")
    assert (out / "x").read_text() == "x"


@pytest.mark.parametrize("marker", [None, "dataset"])
def test_foreign_folder_is_refused_before_any_work(tmp_path, marker):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    if marker:
        (out / OUTPUT_MARKER).write_text(marker + "\n")
    ran = []
    with pytest.raises(HierlocError, match="mine"):
        with atomic_dir(out, "evaluation"):
            ran.append(True)
    assert ran == []
    assert (out / "thesis.tex").read_text() == "precious"
    assert _leftovers(tmp_path, "mine") == []


def test_failure_leaves_the_old_output(tmp_path):
    out = tmp_path / "res"
    with atomic_dir(out, "evaluation") as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_dir(out, "evaluation") as tmp:
            (tmp / "a.txt").write_text("new")
            raise RuntimeError("midway")
    assert (out / "a.txt").read_text() == "old"
    assert _leftovers(tmp_path, "res") == []


def test_a_file_in_the_way_is_refused(tmp_path):
    f = tmp_path / "res"
    f.write_text("a file")
    with pytest.raises(HierlocError, match="not a folder"):
        with atomic_dir(f, "evaluation"):
            pass
    assert f.read_text() == "a file"


@pytest.mark.parametrize("command,attr,kind", [("evaluate", "output", "evaluation"),
                                               ("demo", "output", "demo"),
                                               ("check-loops", "output", "loop check"),
                                               ("simulate", "out", "dataset")])
def test_the_cli_refuses_a_foreign_folder_before_the_work(tmp_path, command, attr, kind,
                                                          monkeypatch):
    """hierloc.cli.args.check_outputs (run before every command) makes atomic_dir's check up
    front."""
    import argparse

    from hierloc.cli.args import check_outputs

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    with pytest.raises(HierlocError, match="did not write"):
        check_outputs(argparse.Namespace(command=command, **{attr: out}))
    (out / "notes.txt").unlink()
    with atomic_dir(out, kind) as tmp:          # an earlier output of the same kind: fine
        (tmp / "r.txt").write_text("1")
    check_outputs(argparse.Namespace(command=command, **{attr: out}))
    other = "evaluation" if kind != "evaluation" else "demo"
    (out / OUTPUT_MARKER).write_text(other + "\n")
    with pytest.raises(HierlocError, match=f"kind '{other}'"):
        check_outputs(argparse.Namespace(command=command, **{attr: out}))
