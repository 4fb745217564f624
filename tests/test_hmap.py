"""The model file (arrays + JSON, versioned, atomic, checked) and the planner API."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from hierloc import HierlocError
from hierloc.hmap import FORMAT_VERSION, Aspect, BottomLevel, HierarchicalMap


def planted_map() -> HierarchicalMap:
    """Four aspects on a square (0-1-2-3-0), three frames each, one transitional frame."""
    rng = np.random.default_rng(0)
    d = 12
    aspect_of = np.array([0, 0, 0, -1, 1, 1, 1, 2, 2, 2, 3, 3, 3])
    frames = np.arange(aspect_of.size) + 100
    aspects, bottom = [], []
    for a in range(4):
        members = frames[aspect_of == a]
        basis = np.linalg.qr(rng.normal(size=(d, 2)))[0]
        aspects.append(Aspect(a, members, rng.normal(size=d), basis, np.array([2.0, 1.0]),
                              rng.normal(size=(3, 2))))
        pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
        bottom.append(BottomLevel(pos, np.array([[0, 1], [1, 2]]), np.zeros(2),
                                  np.array([[0, 2]]) if a == 0 else np.zeros((0, 2), int),
                                  np.zeros((0, 2), int)))
    top_pos = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    top_edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    top_head = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    return HierarchicalMap(
        image_shape=(3, 4), frames=frames, headings=np.linspace(0, 1, frames.size),
        aspect_of_frame=aspect_of, aspects=aspects, top_edges=top_edges, top_headings=top_head,
        top_positions=top_pos, bottom=bottom, global_mean=np.zeros(d),
        global_basis=np.eye(d)[:, :3], global_coeffs=rng.normal(size=(frames.size, 3)),
        params={"seed": 0}, timings={"total": 1.0}, info={"dataset": "planted"},
    )


def test_round_trip_and_bytes(tmp_path):
    m = planted_map()
    m.save(tmp_path / "a.hmap")
    m.save(tmp_path / "b.hmap")
    assert (tmp_path / "a.hmap").read_bytes() == (tmp_path / "b.hmap").read_bytes()
    back = HierarchicalMap.load(tmp_path / "a.hmap")
    assert back.n_aspects == 4
    for a, b in zip(m.aspects, back.aspects, strict=True):
        np.testing.assert_array_equal(a.basis, b.basis)
        np.testing.assert_array_equal(a.members, b.members)
    np.testing.assert_array_equal(back.merged_frames(), [[100, 102]])
    assert back.to_info() == json.loads(json.dumps(m.to_info()))
    assert back.to_info()["transitional"] == [103]
    # no pickles inside: every entry is a plain .npy that loads without allow_pickle
    with zipfile.ZipFile(tmp_path / "a.hmap") as zf:
        assert all(n.endswith(".npy") for n in zf.namelist())


def test_planner_api():
    m = planted_map()
    assert m.route(0, 2) in ([0, 1, 2], [0, 3, 2])
    assert m.route(0, 3) == [0, 3]
    assert m.neighbors(0) == [{"id": 1, "heading": 0.0}, {"id": 3, "heading": pytest.approx(
        np.pi / 2)}]
    np.testing.assert_allclose(m.route_headings([0, 1, 2]), [0.0, np.pi / 2])
    assert m.aspect_of(104) == 1 and m.aspect_of(103) is None
    assert m.local_path(0, 100, 102) == [100, 102]        # the merged pair is a shortcut
    assert m.local_path(1, 104, 106) == [104, 105, 106]
    with pytest.raises(HierlocError, match="must both belong"):
        m.local_path(1, 100, 106)
    with pytest.raises(HierlocError, match="no aspect 9"):
        m.route(0, 9)


def test_local_path_bridges_passes_the_layout_puts_together():
    m = planted_map()
    # aspect 1: two passes (frames 104 | 105, 106) that no edge, merge or loop pair joins;
    # the layout puts 104 next to 106, so the path goes 104 -> 106 -> 105
    m.bottom[1].edges = np.array([[1, 2]])
    m.bottom[1].positions = np.array([[2.0, 0.1], [0.0, 0.0], [2.0, 0.0]])
    assert m.local_path(1, 104, 105) == [104, 106, 105]


def test_load_errors(tmp_path):
    m = planted_map()
    p = m.save(tmp_path / "m.hmap")
    data = p.read_bytes()
    (tmp_path / "trunc.hmap").write_bytes(data[: len(data) // 2])
    with pytest.raises(HierlocError, match="trunc.hmap: unreadable or truncated"):
        HierarchicalMap.load(tmp_path / "trunc.hmap")
    with pytest.raises(HierlocError, match="not found"):
        HierarchicalMap.load(tmp_path / "none.hmap")
    m.info = {"x": 1}
    doc_path = tmp_path / "v.hmap"
    m.save(doc_path)
    # rewrite the JSON entry with another version
    with np.load(doc_path) as z:
        entries = {k: z[k] for k in z.files}
    doc = json.loads(bytes(entries["__model__.json"]).decode())
    doc["version"] = FORMAT_VERSION + 1
    entries["__model__.json"] = np.frombuffer(json.dumps(doc).encode(), np.uint8)
    with open(doc_path, "wb") as fh:
        np.savez(fh, **entries)
    with pytest.raises(HierlocError, match="version"):
        HierarchicalMap.load(doc_path)
    # a flipped array fails its checksum
    doc["version"] = FORMAT_VERSION
    entries["__model__.json"] = np.frombuffer(json.dumps(doc).encode(), np.uint8)
    entries["headings"] = entries["headings"] + 1
    with open(doc_path, "wb") as fh:
        np.savez(fh, **entries)
    with pytest.raises(HierlocError, match="checksum"):
        HierarchicalMap.load(doc_path)
