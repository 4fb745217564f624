"""The README's Python API example runs as written, on the shipped map and a simulated run."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from hierloc.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def _api_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    sec = text.split("## Python API", 1)[1]
    m = re.search(r"```python\n(.*?)```", sec, re.S)
    assert m, "the README's Python API section has no python block"
    return m.group(1)


def test_readme_api_example_runs(tmp_path, monkeypatch, capsys):
    # the example reads data/office relative to the working directory and the shipped
    # model models/office.hmap: simulate a short office run there (the map's own world)
    run = simulate("office", seed=0, size=(48, 192), n_test=40)
    (tmp_path / "data").mkdir()
    run.write(tmp_path / "data" / "office")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "office.hmap").symlink_to(ROOT / "models" / "office.hmap")
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(_api_example(), "README.md", "exec"), ns)
    m, loc, est = ns["m"], ns["loc"], ns["est"]
    assert 0 <= est.aspect < m.n_aspects
    assert np.isfinite(est.heading)
    # the planner part: a route between the first and last aspect, one heading per step,
    # and a local path inside the first aspect of the route that starts and ends where asked
    route, headings, path = ns["route"], ns["headings"], ns["path"]
    assert route[0] == 0 and route[-1] == m.n_aspects - 1
    assert len(headings) == len(route) - 1
    asp = ns["asp"]
    assert path[0] == int(asp.members[0]) and path[-1] == int(asp.members[-1])
    assert loc.method == "filter"
    assert "->" in capsys.readouterr().out
