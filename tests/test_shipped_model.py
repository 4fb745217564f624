"""The shipped demo map (models/office.hmap) and the README's planner example."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierloc.hmap import HierarchicalMap

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "office.hmap"


def test_shipped_model_matches_a_fresh_build(tmp_path):
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.sim import simulate

    shipped = HierarchicalMap.load(MODEL)
    simulate("office", seed=0).write(tmp_path / "office")       # as `make models` does
    fresh = build_map(read_dataset(tmp_path / "office", split="train"), seed=0,
                      progress=False)
    assert shipped.n_aspects == fresh.n_aspects
    for a, b in zip(shipped.aspects, fresh.aspects, strict=True):
        np.testing.assert_array_equal(a.members, b.members)
        assert a.dim == b.dim
    np.testing.assert_array_equal(shipped.aspect_of_frame, fresh.aspect_of_frame)
    assert shipped.params == fresh.params


@pytest.mark.parametrize("cmd", [["info"], ["info", "--json"]])
def test_shipped_model_info(cmd, capsys):
    from hierloc.cli import main

    assert main([cmd[0], str(MODEL), *cmd[1:]]) == 0
    assert "aspects" in capsys.readouterr().out
