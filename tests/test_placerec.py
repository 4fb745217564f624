"""Place-recognition metrics (hierloc.evaluate.placerec): recall@N, precision-recall, average
precision, recall at 100% precision, checked against hand-computed cases and scikit-learn."""

from __future__ import annotations

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.evaluate.placerec import (
    average_precision,
    loop_metrics,
    pr_step,
    pr_summary,
    precision_recall_curve,
    ranked_correct,
    recall_at_full_precision,
    recall_at_n,
    true_revisits,
)

# ---------------------------------------------------------------------------- recall@N


def test_recall_at_n_hand_computed():
    # query 0: first correct at rank 0; query 1: at rank 2; query 2: at rank 6;
    # query 3: none listed but has a positive; query 4: no positive at all
    c = np.zeros((5, 8), bool)
    c[0, 0] = c[0, 3] = True
    c[1, 2] = True
    c[2, 6] = True
    pos = np.array([True, True, True, True, False])
    r = recall_at_n(c, pos, ns=(1, 3, 5, 10))
    assert r["n_queries"] == 5 and r["n_with_positive"] == 4 and r["n_without_positive"] == 1
    assert r["recall@1"] == pytest.approx(1 / 4)
    assert r["recall@3"] == pytest.approx(2 / 4)
    assert r["recall@5"] == pytest.approx(2 / 4)
    # N beyond the 8 listed candidates counts the whole list
    assert r["recall@10"] == pytest.approx(3 / 4)


def test_recall_at_n_default_positive_and_edge_cases():
    c = np.array([[False, True], [False, False]])
    r = recall_at_n(c, ns=(1, 2))
    assert r["n_with_positive"] == 1 and r["recall@1"] == 0.0 and r["recall@2"] == 1.0
    # no query with a positive: undefined, not 0
    r = recall_at_n(np.zeros((3, 4), bool), np.zeros(3, bool))
    assert r["recall@1"] is None and r["n_without_positive"] == 3
    # an empty candidate list is never correct, whatever N
    r = recall_at_n(np.zeros((2, 0), bool), np.array([True, True]), ns=(1, 10))
    assert r["recall@1"] == 0.0 and r["recall@10"] == 0.0
    # all correct
    r = recall_at_n(np.ones((4, 3), bool))
    assert r["recall@1"] == r["recall@5"] == r["recall@10"] == 1.0


def test_recall_at_n_bad_input():
    with pytest.raises(HierlocError, match="bool"):
        recall_at_n(np.zeros((2, 3)))
    with pytest.raises(HierlocError, match="has_positive"):
        recall_at_n(np.zeros((2, 3), bool), np.ones(3, bool))
    with pytest.raises(HierlocError, match="no positive"):
        recall_at_n(np.ones((1, 1), bool), np.zeros(1, bool))
    with pytest.raises(HierlocError, match="positive integers"):
        recall_at_n(np.ones((1, 1), bool), ns=(0,))


def test_ranked_correct_uses_positions():
    cand = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    q = np.array([[0.9, 0.1], [20.0, 20.0]])
    corr, pos = ranked_correct(cand, np.array([[0, 1, -1], [2, 1, 0]]), q, 0.5)
    assert corr.tolist() == [[False, True, False], [False, False, False]]
    assert pos.tolist() == [True, False]


# ---------------------------------------------------------------------------- precision-recall


def test_pr_hand_computed_with_ties():
    # scores 0.9 (right), 0.5 (wrong), 0.5 (right), 0.2 (right): the tie enters together
    y = np.array([True, False, True, True])
    s = np.array([0.9, 0.5, 0.5, 0.2])
    c = precision_recall_curve(y, s)
    np.testing.assert_allclose(c["threshold"], [0.9, 0.5, 0.2])
    np.testing.assert_allclose(c["precision"], [1.0, 2 / 3, 3 / 4])
    np.testing.assert_allclose(c["recall"], [1 / 3, 2 / 3, 1.0])
    # AP = 1/3 * 1 + 1/3 * 2/3 + 1/3 * 3/4
    assert average_precision(y, s) == pytest.approx((1 + 2 / 3 + 3 / 4) / 3)
    assert recall_at_full_precision(y, s) == pytest.approx(1 / 3)
    # a wrong answer tied with the most confident right one: no threshold has precision 1
    assert recall_at_full_precision([True, False, True], [0.8, 0.8, 0.1]) == 0.0
    assert average_precision([True, False, True], [0.8, 0.8, 0.1]) == pytest.approx(
        0.5 * 0.5 + 0.5 * 2 / 3)


def test_pr_all_correct_and_no_positive():
    s = np.array([0.3, 0.1, 0.9])
    assert average_precision(np.ones(3, bool), s) == 1.0
    assert recall_at_full_precision(np.ones(3, bool), s) == 1.0
    assert average_precision(np.zeros(3, bool), s) is None
    assert recall_at_full_precision(np.zeros(3, bool), s) is None
    summ = pr_summary(np.zeros(3, bool), s)
    assert summ["n"] == 3 and summ["n_correct"] == 0 and summ["average_precision"] is None
    # the wrong answers first, the right ones last
    assert recall_at_full_precision([False, True], [0.9, 0.1]) == 0.0
    assert average_precision([False, True], [0.9, 0.1]) == pytest.approx(0.5)
    with pytest.raises(HierlocError, match="finite"):
        average_precision([True], [np.nan])
    with pytest.raises(HierlocError, match="one length"):
        average_precision([True, False], [0.1])


def test_pr_step_area_is_ap():
    rng = np.random.default_rng(3)
    y = rng.random(40) < 0.6
    s = rng.integers(0, 8, 40) / 8.0
    x, p = pr_step(pr_summary(y, s)["curve"])
    area = float(np.sum(np.diff(x) * p[1:]))
    assert area == pytest.approx(average_precision(y, s))


@pytest.mark.parametrize("seed", range(6))
def test_against_scikit_learn(seed):
    metrics = pytest.importorskip("sklearn.metrics")
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 300))
    y = rng.random(n) < rng.uniform(0.1, 0.9)
    if not y.any():
        y[0] = True
    # coarse scores make many ties, the case the definitions must agree on
    s = rng.integers(0, int(rng.integers(2, 30)), n) / 7.0 if seed % 2 else rng.random(n)
    assert average_precision(y, s) == pytest.approx(metrics.average_precision_score(y, s),
                                                    abs=1e-12)
    p_ref, r_ref, t_ref = metrics.precision_recall_curve(y, s)
    c = precision_recall_curve(y, s)
    np.testing.assert_allclose(c["threshold"], t_ref[::-1])
    np.testing.assert_allclose(c["precision"], p_ref[:-1][::-1])
    np.testing.assert_allclose(c["recall"], r_ref[:-1][::-1])
    # recall at 100% precision from scikit-learn's curve
    ref = float(r_ref[:-1][p_ref[:-1] >= 1.0].max()) if (p_ref[:-1] >= 1.0).any() else 0.0
    assert recall_at_full_precision(y, s) == pytest.approx(ref)


# ---------------------------------------------------------------------------- loop closures


def test_true_revisits_and_loop_metrics():
    # a square loop of 4 m sides driven in 0.25 m steps, 80 frames: frames 64.. drive the
    # first side again; frames 62, 63 end the first lap within 0.5 m of frame 0
    u = np.arange(80) * 0.25 % 16.0
    xy = np.stack([np.interp(u, [0, 4, 8, 12, 16], [0, 4, 4, 0, 0]),
                   np.interp(u, [0, 4, 8, 12, 16], [0, 0, 4, 4, 0])], axis=1)
    rev = true_revisits(xy, 0.5, 2.0)
    assert not rev[:62].any() and rev[62:].all()
    # closures: (0, 64) right, (4, 70) right (0.5 m), (20, 72) wrong (2.2 m), (66, 67)
    # right but consecutive; the wrong one is the second most alike
    pairs = np.array([[0, 64], [4, 70], [20, 72], [66, 67]])
    ok_dist = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1)
    assert (ok_dist <= 0.5).tolist() == [True, True, False, True]
    scores = np.array([-0.1, -0.5, -0.2, -0.3])
    m = loop_metrics(pairs, scores, xy, 0.5, 2.0, ns=(1, 5))
    assert m["n_closures"] == 4 and m["n_correct"] == 3
    # PR over closures by score: -0.1 right, -0.2 wrong, -0.3 right, -0.5 right
    assert m["average_precision"] == pytest.approx((1 + 2 / 3 + 3 / 4) / 3)
    assert m["recall_at_100_precision"] == pytest.approx(1 / 3)
    # recall@N over the 18 revisits 62..79: correct closures end at 64, 67 and 70
    assert m["n_with_positive"] == 18 and m["n_without_positive"] == 62
    assert m["recall@1"] == pytest.approx(3 / 18) and m["recall@5"] == pytest.approx(3 / 18)
    # two closures ending at one frame: ranked by score, the better one first
    m = loop_metrics(np.array([[20, 72], [8, 72]]), np.array([-0.1, -0.4]), xy, 0.5, 2.0,
                     ns=(1, 2))
    assert m["recall@1"] == 0.0 and m["recall@2"] == pytest.approx(1 / 18)
    with pytest.raises(HierlocError, match="outside"):
        loop_metrics(np.array([[0, 80]]), np.array([0.0]), xy)


# ---------------------------------------------------------------------------- localization


def test_appearance_ranking_planted():
    from types import SimpleNamespace

    from hierloc.compass import heading_from_shift
    from hierloc.evaluate.placerec import appearance_ranking

    rng = np.random.default_rng(5)
    h, w, n, p = 4, 16, 12, 6
    train = rng.random((n, h, w)).astype(np.float32)
    X = train.reshape(n, -1)
    mean = X.mean(axis=0)
    basis = np.linalg.svd((X - mean).T, full_matrices=False)[0][:, :p].astype(np.float32)
    hm = SimpleNamespace(image_shape=(h, w), frames=np.arange(100, 100 + n),
                         global_mean=mean, global_basis=basis,
                         global_coeffs=((X - mean) @ basis).astype(np.float64))
    # query q: training view j turned by -s columns, reported at heading of shift s, matched
    # (wrongly) to another frame: that frame first, then j, then the rest by distance
    js, ss, wrong = np.array([3, 7, 0]), np.array([5, 0, 11]), np.array([1, 2, 9])
    queries = np.stack([np.roll(train[j], -s, axis=1) for j, s in zip(js, ss, strict=True)])
    heads = heading_from_shift(ss, w)
    rk = appearance_ranking(hm, queries, heads, hm.frames[wrong], k=5)
    assert rk.shape == (3, 5)
    assert rk[:, 0].tolist() == wrong.tolist() and rk[:, 1].tolist() == js.tolist()
    for q in range(3):
        c = (np.roll(queries[q], ss[q], axis=1).reshape(-1) - mean) @ basis
        d = np.linalg.norm(hm.global_coeffs - c, axis=1)
        d[wrong[q]] = -1.0
        assert rk[q].tolist() == np.argsort(d)[:5].tolist()
    # k beyond the map: every frame once
    full = appearance_ranking(hm, queries, heads, hm.frames[wrong], k=50)
    assert full.shape == (3, n) and all(sorted(r) == list(range(n)) for r in full.tolist())
    with pytest.raises(HierlocError, match="not a training frame"):
        appearance_ranking(hm, queries, heads, [0, 1, 2])


def test_localization_metrics_hand_computed():
    from types import SimpleNamespace

    from hierloc.evaluate.placerec import localization_metrics

    # training frames on a line 1 m apart; three queries, one far from every frame
    hm = SimpleNamespace(truth=np.c_[np.arange(5.0), np.zeros(5), np.full(5, np.nan)])
    q = np.array([[0.1, 0.0], [3.0, 0.2], [2.0, 9.0]])
    ranking = np.array([[0, 1, 2], [1, 3, 4], [2, 3, 4]])     # column 0: the matched frame
    m = localization_metrics(hm, ranking, [0.9, 0.8, 0.7], q, threshold=0.5, ns=(1, 2))
    assert m["n_with_positive"] == 2 and m["n_without_positive"] == 1
    assert m["recall@1"] == 0.5 and m["recall@2"] == 1.0
    # answers by confidence: right (0.9), wrong (0.8), wrong (0.7): AP 1, recall@100%P 1
    assert m["n_correct"] == 1 and m["average_precision"] == 1.0
    assert m["recall_at_100_precision"] == 1.0
    with pytest.raises(HierlocError, match="ground truth"):
        localization_metrics(SimpleNamespace(truth=None), ranking, [1, 1, 1], q)


def test_summary_is_strict_json():
    import json

    doc = pr_summary(np.zeros(4, bool), [0.1, 0.2, 0.2, 0.3])
    assert doc["curve"]["recall"] == [None, None, None]
    json.dumps(doc, allow_nan=False)
