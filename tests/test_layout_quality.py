"""Tests of the layout quality of hierloc.evaluate.layout (Štivec et al. Sect. 2.3): the
similarity-aligned relative residual, pieces, passes, merge precision and recall on a planted
map, and ``hierloc evaluate layout MODEL DATASET``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.evaluate.layout import (
    CROSS_PASS_M,
    TRUE_REVISIT_M,
    align_onto,
    count_pieces,
    layout_quality,
    pass_labels,
    relative_residual,
)
from hierloc.hmap import Aspect, BottomLevel, HierarchicalMap


def _similarity(x, angle, scale, shift, reflect=False):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    if reflect:
        R = R @ np.diag([1.0, -1.0])
    return scale * x @ R.T + shift


def _residual_by_search(a, b):
    """The relative residual by explicit least squares over the rotations and reflections (a
    fine grid of angles; for each, scale and translation solved in closed form)."""
    b0 = b - b.mean(0)
    best = np.inf
    for reflect in (False, True):
        for ang in np.linspace(0, 2 * np.pi, 7201):
            q = _similarity(a - a.mean(0), ang, 1.0, 0.0, reflect)
            s = max(0.0, float(np.sum(q * b0)) / float(np.sum(q * q)))
            best = min(best, float(np.mean(np.sum((b0 - s * q) ** 2, 1))))
    return np.sqrt(best / np.mean(np.sum(b0 ** 2, 1)))


def test_residual_zero_up_to_a_similarity_and_near_one_at_random():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.normal(size=(60, 2)), axis=0)
    for reflect in (False, True):
        lay = _similarity(t, 1.3, 0.07, np.array([5.0, -2.0]), reflect)
        assert relative_residual(lay, t) < 1e-6
        np.testing.assert_allclose(align_onto(lay, t), t, atol=1e-8)
    rand = [relative_residual(rng.normal(size=(300, 2)), rng.normal(size=(300, 2)))
            for _ in range(5)]
    assert 0.95 < np.mean(rand) <= 1.0
    assert relative_residual(np.zeros((10, 2)), t[:10]) == 1.0      # collapsed layout
    # a known deformation: the closed form agrees with a brute-force search
    lay = t + rng.normal(scale=2.0, size=t.shape)
    assert relative_residual(lay, t) == pytest.approx(_residual_by_search(lay, t), abs=2e-4)


def test_residual_bad_input():
    with pytest.raises(HierlocError, match="at least 3"):
        relative_residual(np.zeros((2, 2)), np.ones((2, 2)))
    with pytest.raises(HierlocError, match="one shape"):
        relative_residual(np.zeros((4, 2)), np.zeros((5, 2)))
    with pytest.raises(HierlocError, match="one place"):
        relative_residual(np.random.default_rng(0).normal(size=(4, 2)), np.ones((4, 2)))
    with pytest.raises(HierlocError, match="finite"):
        relative_residual(np.full((4, 2), np.nan), np.eye(4, 2))


def test_pieces_and_passes_planted():
    # 0-1-2 a chain, 3-4 a chain, 5 alone, 6-7 joined by a loop pair only
    edges = np.array([[0, 1], [1, 2], [3, 4]])
    assert count_pieces(8, edges) == 5
    assert count_pieces(8, edges, np.array([[6, 7]])) == 4
    assert count_pieces(8, edges, np.array([[6, 7]]), np.array([[2, 3], [4, 5]])) == 2
    assert count_pieces(0) == 0
    np.testing.assert_array_equal(pass_labels([3, 4, 7, 8, 20, 21, 24, 28], 3),
                                  [0, 0, 0, 0, 1, 1, 1, 2])


def _planted_map(merged, top=None):
    """One aspect of two passes 0.2 m apart (frames 0-9 along y = 0 and 20-29 along
    y = 0.2, 0.1 m spacing), laid out exactly as the truth, and a second aspect (frames
    10-14) laid out at random; ``merged`` local member pairs of the first aspect."""
    x = np.arange(10) * 0.1
    truth = np.zeros((30, 2))
    truth[:10, 0] = x
    truth[20:, 0] = x
    truth[20:, 1] = 0.2
    truth[10:20] = np.stack([np.linspace(1.5, 2.5, 10), np.linspace(0, 1, 10)], 1)
    frames = np.arange(30)
    aof = np.full(30, -1)
    mem0 = np.r_[0:10, 20:30]
    mem1 = np.arange(10, 15)
    aof[mem0], aof[mem1] = 0, 1
    rng = np.random.default_rng(1)

    def asp(k, mem):
        return Aspect(k, mem, np.zeros(4), np.zeros((4, 1)), np.ones(1), np.zeros((mem.size, 1)))

    e0 = np.array([[k, k + 1] for k in range(19) if k != 9])
    bl0 = BottomLevel(_similarity(truth[mem0], 0.4, 3.0, 1.0), e0, np.zeros(len(e0)),
                      np.asarray(merged, np.int64).reshape(-1, 2), np.asarray(merged,
                                                                              np.int64))
    e1 = np.array([[k, k + 1] for k in range(4)])
    bl1 = BottomLevel(rng.normal(size=(5, 2)), e1, np.zeros(4), np.zeros((0, 2), np.int64),
                      np.zeros((0, 2), np.int64))
    cen = np.stack([truth[mem0].mean(0), truth[mem1].mean(0)])
    m = HierarchicalMap(
        image_shape=(2, 2), frames=frames, headings=np.zeros(30), aspect_of_frame=aof,
        aspects=[asp(0, mem0), asp(1, mem1)], top_edges=np.array([[0, 1]]),
        top_headings=np.zeros(1), top_positions=cen if top is None else top, bottom=[bl0, bl1],
        global_mean=np.zeros(4), global_basis=np.zeros((4, 1)), global_coeffs=np.zeros((30, 1)),
        info={"layout_converged": {"top": True, "bottom": [True, False]}})
    return m, truth


def _recall_by_loops(truth, passes, groups):
    """Cross-pass pairs within CROSS_PASS_M and those tied by a merge, by plain loops."""
    n, pairs, hit = len(truth), 0, 0
    d = np.linalg.norm(truth[:, None] - truth[None], axis=2)
    for i in range(n):
        for j in range(i + 1, n):
            if passes[i] == passes[j] or d[i, j] > CROSS_PASS_M:
                continue
            pairs += 1
            tied = any(groups[w] == groups[i] and passes[w] == passes[j]
                       and d[w, j] <= TRUE_REVISIT_M for w in range(n)) or any(
                groups[w] == groups[j] and passes[w] == passes[i]
                and d[w, i] <= TRUE_REVISIT_M for w in range(n))
            hit += tied
    return pairs, hit


def test_layout_quality_on_a_planted_map():
    good = [[k, 10 + k] for k in range(5)]
    bad = [[9, 10]]                                     # 0.9 m apart
    m, truth = _planted_map(good + bad, top=None)
    q = layout_quality(m, truth)
    s, a0, a1 = q["summary"], q["aspects"][0], q["aspects"][1]
    assert a0["residual"] < 1e-6 and a1["residual"] > 0.3
    assert s["top_residual"] is None                    # two aspects: no residual
    assert a0["pieces"] == 1 and a1["pieces"] == 1 and a0["passes"] == 2
    assert s["aspects_one_piece"] == 2 and s["aspects_split_places"] == 0
    assert a0["converged"] is True and a1["converged"] is False
    assert s["layouts_converged"] == 2 and s["layouts"] == 3
    assert s["merged"] == 6 and s["merge_precision"] == pytest.approx(5 / 6)
    groups = np.arange(20)
    for u, v in good + bad:
        groups[groups == groups[v]] = groups[u]
    pairs, hit = _recall_by_loops(truth[m.aspects[0].members], pass_labels(
        m.aspects[0].members, 3), groups)
    assert (s["cross_pass_pairs"], s["cross_pass_recalled"]) == (pairs, hit)
    assert pairs == 28 and 0 < hit < pairs
    # without merges: one piece per pass, split at 0.2 m (a true revisit, not separate places)
    m2, _ = _planted_map([])
    q2 = layout_quality(m2, truth)
    assert q2["aspects"][0]["pieces"] == 2 and q2["summary"]["merge_precision"] is None
    assert q2["summary"]["merge_recall"] == 0.0
    assert q2["aspects"][0]["pieces_apart_m"] == pytest.approx(0.2)
    assert q2["summary"]["aspects_split_places"] == 0
    with pytest.raises(HierlocError, match="one position per training frame"):
        layout_quality(m, truth[:5])


def test_evaluate_layout_command(rooms_run, rooms_map, tmp_path, capsys):
    from hierloc.cli import main

    out = tmp_path / "lay"
    assert main(["evaluate", "layout", str(rooms_map), str(rooms_run[0]), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "top level" in printed and "bottom level" in printed
    rep = json.loads((out / "report.json").read_text())
    assert rep["kind"] == "layout-quality" and "timing" not in rep
    assert len(rep["aspects"]) == rep["n_aspects"]
    for key in ("top_residual", "bottom_residual_median", "bottom_residual_weighted",
                "aspects_one_piece", "layouts_converged", "merge_precision", "merge_recall"):
        assert key in rep["summary"]
    assert (out / "layouts.png").is_file() and "Layout quality" in (out / "report.md").read_text()
    # three paths, or a dataset without ground truth: one line, exit 2, nothing written
    bad = tmp_path / "bad"
    assert main(["evaluate", "layout", str(rooms_map), str(rooms_run[0]), str(rooms_run[0]),
                 "-o", str(bad)]) == 2
    assert "MODEL DATASET" in capsys.readouterr().err and not bad.exists()


def test_truth_is_required(rooms_map, tmp_path):
    from hierloc.evaluate.layout import training_truth

    m = HierarchicalMap.load(rooms_map)

    class NoTruth:
        poses = None
        root = tmp_path

    with pytest.raises(HierlocError, match="needs ground truth"):
        training_truth(m, NoTruth())
