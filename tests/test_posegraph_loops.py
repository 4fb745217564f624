"""Tests of the loop check as a safeguard (hierloc.loops, ``hierloc check-loops``; Štivec et
al. Sect. 2.3 "Loop closing"): closures from a file, perceptual-aliasing false closures, and
``--apply`` writing a map with the verdicts applied."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.hmap import HierarchicalMap
from hierloc.loops import LoopReport, apply_loop_check, read_closures
from hierloc.posegraph import aliasing_closures

# --------------------------------------------------------------------------- --closures


def _csv(tmp_path, text, name="c.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_read_closures_good_and_bad(tmp_path):
    frames = np.arange(10, 30)
    got = read_closures(_csv(tmp_path, "b,a,score\n12,20,0.5\n25,11,0.1\n\n"), frames)
    np.testing.assert_array_equal(got, [[20, 12], [11, 25]])
    for text, match in [
        ("x,y\n1,2\n", "must name columns a and b"),
        ("a,b\n12,99\n", "line 2: frame 99 is not a training frame"),
        ("a,b\n12,20\n13,14\n20,12\n", "line 4: closure 20,12 repeats line 2"),
        ("a,b\n12,1.5\n", "line 2: column b must be a frame index"),
        ("a,b\n12,12\n", "two different frames"),
        ("a,b\n12\n", "line 2: expected 2 columns"),
        ("a,b\n", "no closures below the header"),
        ("", "empty file"),
    ]:
        with pytest.raises(HierlocError, match=match):
            read_closures(_csv(tmp_path, text), frames)
    with pytest.raises(HierlocError, match="file not found"):
        read_closures(tmp_path / "none.csv", frames)


# --------------------------------------------------------------------------- aliasing


def test_aliasing_closures_are_the_most_alike_far_pairs():
    rng = np.random.default_rng(0)
    n = 80
    truth = np.stack([np.arange(n) * 0.2, np.zeros(n)], 1)       # a straight 16 m run
    app = rng.normal(size=(n, 6))
    app[70] = app[5] + 1e-3                     # an aliased place: far apart, nearly alike
    app[60] = app[40] + 2e-3
    app[9] = app[1] + 1e-4                      # alike but only 1.6 m apart: not "far"
    out = aliasing_closures(3, app, truth, min_dist=2.0, min_sep_frames=5)
    assert out[:2].tolist() == [[5, 70], [40, 60]]
    d = np.linalg.norm(truth[out[:, 0]] - truth[out[:, 1]], axis=1)
    assert np.all(d >= 2.0) and np.all(out[:, 1] - out[:, 0] >= 5)
    # the reference: the third pair is the most alike remaining far pair (brute force)
    best = min(((np.linalg.norm(app[a] - app[b]), a, b) for a in range(n)
                for b in range(a + 5, n) if abs(truth[a, 0] - truth[b, 0]) >= 2.0
                and not (abs(a - 5) <= 5 and abs(b - 70) <= 5)
                and not (abs(a - 40) <= 5 and abs(b - 60) <= 5)))
    assert out[2].tolist() == [best[1], best[2]]
    np.testing.assert_array_equal(out, aliasing_closures(3, app, truth, 2.0, 5))  # no draw
    assert aliasing_closures(0, app, truth).shape == (0, 2)
    with pytest.raises(HierlocError, match="cannot inject 5000 false closures: 80 positions"):
        aliasing_closures(5000, app, truth)
    with pytest.raises(HierlocError, match="could not find"):
        aliasing_closures(3, app, truth, min_dist=100.0)
    with pytest.raises(HierlocError, match="one row per position"):
        aliasing_closures(3, app[:5], truth)


# --------------------------------------------------------------------------- --apply


def _report(closures):
    doc = {"closures": closures,
           "summary": {"n_closures": len(closures),
                       "n_accepted": sum(c["accepted"] for c in closures),
                       "n_rejected": sum(not c["accepted"] for c in closures),
                       "by_source": {}}}
    return LoopReport(doc, None, None)


def test_apply_undoes_rejected_merges_and_adds_accepted_closures(rooms_map):
    m = HierarchicalMap.load(rooms_map)
    k = next(i for i, b in enumerate(m.bottom) if len(b.merged))
    bl, mem = m.bottom[k], m.aspects[k].members
    u, v = (int(x) for x in bl.merged[0])
    a_other = next(i for i, a in enumerate(m.aspects) if i != k and a.members.size)
    closures = [
        {"a": int(mem[u]), "b": int(mem[v]), "source": "force-model", "accepted": False},
        {"a": int(mem[0]), "b": int(mem[-1]), "source": "file", "accepted": True},
        {"a": int(mem[0]), "b": int(m.aspects[a_other].members[0]), "source": "file",
         "accepted": True},
        {"a": int(mem[1]), "b": int(mem[-2]), "source": "injected", "accepted": True},
    ]
    new, rec = apply_loop_check(m, _report(closures), seed=3)
    nb = new.bottom[k]
    assert [u, v] not in np.sort(nb.merged, axis=1).tolist()
    assert [u, v] not in np.sort(nb.loop_pairs, axis=1).tolist()
    assert [0, mem.size - 1] in np.sort(nb.loop_pairs, axis=1).tolist()
    assert [1, mem.size - 2] not in np.sort(nb.loop_pairs, axis=1).tolist()  # never injected
    assert rec["merges_undone"] == [[int(mem[u]), int(mem[v])]]
    assert rec["closures_added"] == [[int(mem[0]), int(mem[-1])]]
    assert len(rec["closures_skipped_across_aspects"]) == 1
    assert rec["aspects_relaid"] == [k]
    assert new.loop_checks == [rec] and m.loop_checks == []      # the input map is untouched
    for j in range(m.n_aspects):                                # other aspects unchanged
        if j != k:
            np.testing.assert_array_equal(new.bottom[j].positions, m.bottom[j].positions)
    again, _ = apply_loop_check(m, _report(closures), seed=3)   # seeded: same layout
    np.testing.assert_array_equal(again.bottom[k].positions, nb.positions)


def test_apply_keeps_the_springs_of_a_rejected_pair_that_claim_no_place(rooms_map):
    from hierloc.topology import ForceParams, bottom_springs, layout

    m = HierarchicalMap.load(rooms_map)
    k, lp, ll = next((i, *bottom_springs(m, i)) for i in range(m.n_aspects)
                     if bottom_springs(m, i)[1] is not None
                     and np.any(bottom_springs(m, i)[1] >= 1.0))
    j = int(np.flatnonzero(ll >= 1.0)[0])                # a pair held some steps apart
    mem, bl = m.aspects[k].members, m.bottom[k]
    u, v = (int(x) for x in lp[j])
    closures = [{"a": int(mem[u]), "b": int(mem[v]), "source": "force-model",
                 "accepted": False}]
    new, rec = apply_loop_check(m, _report(closures), seed=3)
    assert rec["aspects_relaid"] == [k] and rec["merges_undone"] == [[int(mem[u]), int(mem[v])]]
    # the reference: the aspect laid out with every one of its springs, the same seed
    rng = np.random.default_rng(np.random.SeedSequence(3, spawn_key=(2, k)))
    ref = layout(mem.size, bl.edges, bl.headings, np.sort(lp, axis=1), ForceParams(), rng,
                 loop_lengths=ll)
    np.testing.assert_allclose(new.bottom[k].positions, ref.positions)
    # a rejected pair whose spring claims one place loses it (as in the test above)
    same = np.flatnonzero(ll < 1.0)
    assert len(same)
    w0, w1 = (int(x) for x in lp[same[0]])
    gone, _ = apply_loop_check(m, _report([{"a": int(mem[w0]), "b": int(mem[w1]),
                                            "source": "force-model", "accepted": False}]),
                               seed=3)
    assert not np.allclose(gone.bottom[k].positions, ref.positions)


# --------------------------------------------------------------------------- command line


def test_check_loops_closures_inject_and_apply(rooms_run, rooms_map, tmp_path, capsys):
    pytest.importorskip("gtsam")
    from hierloc.cli import main

    m = HierarchicalMap.load(rooms_map)
    mem = next(a.members for a in m.aspects if a.members.size > 4)
    good = _csv(tmp_path, f"a,b\n{mem[0]},{mem[1]}\n{m.frames[0]},{m.frames[-1]}\n", "good.csv")
    out = tmp_path / "checked.hmap"
    rc = main(["check-loops", str(rooms_map), str(rooms_run[0]), "--closures", str(good),
               "--inject-false", "5", "--apply", "-o", str(out), "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    src = [c["source"] for c in doc["closures"]]
    assert src.count("file") == 2 and src.count("injected") == 5
    assert "perceptual aliasing" in doc["summary"]["injected_kind"]
    assert set(doc["summary"]["ground_truth"]["by_source"]) >= {"file", "injected"}
    assert doc["applied"]["checked"] == len(doc["closures"])
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)["info"]
    assert info["loop_checks"] == [doc["applied"]]
    # bad --closures: one line, exit 2, nothing written
    for text in ("a,c\n1,2\n", f"a,b\n{mem[0]},999999\n",
                 f"a,b\n{mem[0]},{mem[1]}\n{mem[1]},{mem[0]}\n"):
        bad = _csv(tmp_path, text, "bad.csv")
        for extra in (["-o", str(tmp_path / "rep")], ["--apply", "-o", str(tmp_path / "x.hmap")]):
            rc = main(["check-loops", str(rooms_map), str(rooms_run[0]), "--closures", str(bad),
                       *extra])
            err = capsys.readouterr().err
            assert rc == 2 and err.count("\n") == 1 and err.startswith("hierloc: error: ")
    assert not (tmp_path / "rep").exists() and not (tmp_path / "x.hmap").exists()
    rc = main(["check-loops", str(rooms_map), str(rooms_run[0]), "--apply"])
    assert rc == 2 and "-o MODEL2.hmap" in capsys.readouterr().err
