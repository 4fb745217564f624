"""evaluation/relayout_top.py: the top level of a built map laid out again from the stored
map with the build's layout seed is the one the build stored (so the script's figures are
those a rebuild would give)."""

import importlib.util
from pathlib import Path

import numpy as np

from hierloc.hmap import HierarchicalMap

SCRIPT = Path(__file__).resolve().parents[1] / "evaluation" / "relayout_top.py"


def _script():
    spec = importlib.util.spec_from_file_location("relayout_top", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_stored_top_level_is_laid_out_again_from_the_map(rooms_map):
    mod = _script()
    hm = HierarchicalMap.load(rooms_map)                # built with --seed 0
    again, _ = mod.top_positions(hm, 0)
    np.testing.assert_allclose(again, hm.top_positions, atol=1e-9)
    other_seed, _ = mod.top_positions(hm, 1)
    assert not np.allclose(other_seed, hm.top_positions, atol=1e-6)
    # the edges between the visits' centroids give another top level: the build used the
    # aspects' centroids
    visits, _ = mod.top_positions(hm, 0, centroids=False)
    assert not np.allclose(visits, hm.top_positions, atol=1e-6)
