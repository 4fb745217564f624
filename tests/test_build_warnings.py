"""Noise scales measured on every image alone, and the warnings of a degenerate map.

The thresholds of the multiple eigenspaces (Štivec et al., Sect. 2.1) scale with a noise
variance; these tests check the per-image scales (:mod:`hierloc.aspects.noise`) against
planted values and frame order, that a sparse capture still gives several aspects, and that
every planted degenerate input gives its warning (:func:`hierloc.build.map_warnings`), stored
in the model and shown by ``hierloc build`` / ``hierloc info``.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.aspects import (
    AspectParams,
    NoiseScaleParams,
    estimate_noise,
    make_workspace,
    noise_scale,
)
from hierloc.aspects.noise import rotation_change, sensor_noise
from hierloc.build import BuildParams, build_map, map_warnings
from hierloc.data.dataset import Dataset
from hierloc.hmap import HierarchicalMap

SIZE = (24, 96)


# ------------------------------------------------------------------ fixtures
def smooth_panoramas(rng, n, h=24, w=96):
    """Distinct panoramas of low angular and vertical frequency (no pixel-scale texture)."""
    r = np.arange(h)[:, None] / h
    c = np.arange(w)[None, :] * 2 * np.pi / w
    out = np.empty((n, h, w))
    for i in range(n):
        a, ph = rng.uniform(0.05, 0.2, 3), rng.uniform(0, 2 * np.pi, 3)
        out[i] = (0.5 + 0.2 * r + a[0] * np.sin(c + ph[0]) * np.cos(np.pi * r)
                  + a[1] * np.sin(2 * c + ph[1]) + a[2] * np.cos(3 * c + ph[2]) * r)
    return out


def as_dataset(images, poses=None, odometry=None, name="planted"):
    n = len(images)
    return Dataset(root=Path(f"/nonexistent/{name}"), header=[], columns={},
                   meta={"name": name}, index=np.arange(n),
                   images=np.asarray(images, np.float32), poses=poses, odometry=odometry,
                   split=np.array(["train"] * n))


@pytest.fixture(scope="module")
def office():
    sim = pytest.importorskip("hierloc.sim")
    return sim.simulate("office", seed=0, size=SIZE, n_test=2).select("train")


def subset(run, idx, odometry=True):
    idx = np.asarray(idx)
    return as_dataset(run.images[idx], run.poses[idx],
                      run.odometry[idx] if odometry else None, name="office")


@pytest.fixture(scope="module")
def healthy(office):
    return build_map(subset(office, np.arange(120)), seed=0, progress=False)


@pytest.fixture(scope="module")
def sparse(office):
    """Every 10th frame: about a metre apart."""
    return subset(office, np.arange(0, len(office), 10))


@pytest.fixture(scope="module")
def few_map(office):
    return build_map(subset(office, np.arange(0, 80, 10)), seed=0, progress=False)


def has(warnings, text):
    return any(text in w for w in warnings)


# ------------------------------------------------------------------ noise scales
def test_sensor_noise_recovers_planted_level_independent_of_order():
    rng = np.random.default_rng(0)
    clean = smooth_panoramas(rng, 12)
    assert np.median(sensor_noise(clean)) < 0.002      # the kernel cancels smooth structure
    noisy = clean + rng.normal(0.0, 0.02, clean.shape)
    assert np.median(sensor_noise(noisy)) == pytest.approx(0.02, rel=0.03)
    assert np.median(sensor_noise(noisy, "immerkaer")) == pytest.approx(0.02, rel=0.05)
    perm = rng.permutation(12)
    np.testing.assert_array_equal(sensor_noise(noisy[perm]), sensor_noise(noisy)[perm])
    with pytest.raises(HierlocError, match="method"):
        sensor_noise(noisy, "median")
    with pytest.raises(HierlocError, match="H >= 3"):
        sensor_noise(np.zeros((2, 2, 10)))


def test_rotation_change_matches_a_rolled_image():
    rng = np.random.default_rng(1)
    imgs = smooth_panoramas(rng, 5) + rng.normal(0, 0.01, (5, *SIZE))
    # a rotation by whole columns is np.roll: the reference computed another way
    for k in (1, 3):
        ref = 0.5 * np.mean((np.roll(imgs, k, axis=2) - imgs) ** 2, axis=(1, 2))
        np.testing.assert_allclose(rotation_change(imgs, 360.0 * k / SIZE[1]), ref, rtol=1e-9)
    # pure i.i.d. noise of variance s^2 shifted by a whole column: s^2
    noise = rng.normal(0, 0.03, (40, *SIZE))
    assert np.median(rotation_change(noise, 3.75)) == pytest.approx(0.03 ** 2, rel=0.05)
    # an image constant along the azimuth does not change under rotation
    flat = np.tile(np.linspace(0, 1, SIZE[0])[:, None], (1, SIZE[1]))[None]
    assert rotation_change(flat, 1.875)[0] == pytest.approx(0.0, abs=1e-20)
    with pytest.raises(HierlocError, match="degrees"):
        rotation_change(imgs, 0.0)


def test_bounded_noise_scale_ignores_frame_order_on_distinct_places():
    rng = np.random.default_rng(2)
    imgs = smooth_panoramas(rng, 20) + rng.normal(0, 0.01, (20, *SIZE))
    X = imgs.reshape(20, -1)
    s2, st = noise_scale(make_workspace(X, "gram"), AspectParams(), imgs)
    # consecutive frames are different places: the rotation change is the scale
    assert st["noise_source"] == "rotation"
    assert st["sigma2_sequence"] > 0.5 * st["sigma2_pairs"]
    assert s2 == st["sigma2_rotation"] < 0.5 * st["sigma2_sequence"]
    perm = rng.permutation(20)
    s2p, _ = noise_scale(make_workspace(X[perm], "gram"), AspectParams(), imgs[perm])
    assert s2p == pytest.approx(s2, rel=1e-12)
    assert st["sigma2_sensor"] == pytest.approx(0.01 ** 2, rel=0.1)


def test_bounded_noise_scale_keeps_the_frame_to_frame_change_of_a_dense_drive():
    rng = np.random.default_rng(5)
    view = smooth_panoramas(rng, 1)[0]
    drift = smooth_panoramas(rng, 1)[0] - 0.5
    t = np.linspace(0, 1, 30)[:, None, None]
    imgs = view + t * drift + rng.normal(0, 0.005, (30, *SIZE))   # changing a little per frame
    ws = make_workspace(imgs.reshape(30, -1), "gram")
    s2, st = noise_scale(ws, AspectParams(), imgs)
    assert st["noise_source"] == "sequence"
    assert st["sigma2_sequence"] < 0.2 * st["sigma2_pairs"]
    assert s2 == estimate_noise(ws, "sequence")
    # the same frames in random order are no drive: the rotation change takes over
    perm = rng.permutation(30)
    s2p, stp = noise_scale(make_workspace(imgs[perm].reshape(30, -1), "gram"), AspectParams(),
                           imgs[perm])
    assert stp["noise_source"] == "rotation" and s2p == stp["sigma2_rotation"]
    # without the panoramas' shape there is no rotation, and the sequence scale stays
    assert noise_scale(ws, AspectParams(), None)[0] == s2
    with pytest.raises(HierlocError, match="NoiseScaleParams.sequence_fraction"):
        NoiseScaleParams(sequence_fraction=0.0)
    with pytest.raises(HierlocError, match="NoiseScaleParams.rotation_deg"):
        NoiseScaleParams(rotation_deg=400)


# ------------------------------------------------------------------ sparse captures
def test_sparse_run_builds_several_aspects(sparse):
    m = build_map(sparse, seed=0, progress=False)
    assert m.info["noise_source"] == "rotation"
    assert m.info["noise_sigma2"] == pytest.approx(m.info["image_noise_sigma2"])
    assert m.n_aspects > 1
    assert m.global_basis.shape[1] >= 2
    assert not has(m.warnings, "one visual aspect")


# ------------------------------------------------------------------ warnings
def test_healthy_dense_run_has_no_warning(healthy):
    assert healthy.n_aspects > 1
    assert healthy.info["compass_disagreement"] == 0.0
    assert healthy.warnings == []
    assert map_warnings(healthy) == []


def test_one_aspect_over_many_places_warns(sparse):
    # thresholds far too loose for the images: MDL keeps one eigenspace for all of them
    p = BuildParams(aspects=AspectParams(noise=NoiseScaleParams(sigma=1.0)), compass_check=False)
    m = build_map(sparse, p, seed=0, progress=False)
    assert m.n_aspects == 1
    assert has(m.warnings, "one visual aspect")
    assert "compass_disagreement" not in m.info


def test_standing_still_warns_about_dimensions_not_places():
    rng = np.random.default_rng(3)
    view = smooth_panoramas(rng, 1)[0]
    m = build_map(as_dataset(view + rng.normal(0, 0.01, (12, *SIZE))), seed=0,
                  progress=False)
    assert m.n_aspects == 1 and sum(a.dim for a in m.aspects) < 2
    assert has(m.warnings, "eigenspaces have")
    assert not has(m.warnings, "one visual aspect")        # no visual change to span
    assert m.global_basis.shape[1] == 2                    # min_global_dim


def test_unordered_tour_warns_about_the_compass(office):
    idx = np.random.default_rng(4).permutation(np.arange(0, len(office), 12))
    m = build_map(subset(office, idx, odometry=False), seed=0, progress=False)
    assert m.info["compass_disagreement"] > 0.5
    assert has(m.warnings, "compass headings are unreliable")
    assert m.n_aspects > 1


def test_too_few_frames_warn_and_fewer_refuse(office, few_map):
    assert has(few_map.warnings, "only 8 frames")
    with pytest.raises(HierlocError, match="5 frames are too few"):
        build_map(subset(office, np.arange(5)), seed=0, progress=False)


def test_planted_map_defects_give_their_warnings(healthy):
    n = healthy.frames.size
    trans = replace(healthy, aspect_of_frame=np.where(np.arange(n) < 0.6 * n, -1,
                                                      healthy.aspect_of_frame))
    frac = np.mean(trans.aspect_of_frame < 0)
    got = map_warnings(trans)
    assert len(got) == 1
    assert got[0].startswith(f"{100 * frac:.0f}% of the frames are in transitional fields")
    # Procedure 1's flag warns only where the two-pass check was not run
    info = {k: v for k, v in healthy.info.items() if not k.startswith("compass_disagree")}
    stuck = replace(healthy, info={**info, "compass_converged": False})
    assert has(map_warnings(stuck), "Procedure 1 on the first frames did not converge")
    checked = replace(healthy, info={**healthy.info, "compass_converged": False})
    assert map_warnings(checked) == []
    flat = replace(healthy, global_basis=healthy.global_basis[:, :1],
                   global_coeffs=healthy.global_coeffs[:, :1])
    assert has(map_warnings(flat), "global eigenspace has 1 dimension")


def test_every_warning_is_cause_then_what_to_try(few_map, healthy):
    ws = few_map.warnings + map_warnings(replace(healthy, info={
        **healthy.info, "compass_converged": False, "compass_disagreement": 0.9}))
    assert len(ws) >= 3
    for w in ws:
        cause, todo = w.split("; ")       # exactly one separator
        assert cause and todo


# ------------------------------------------------------------------ storage and CLI
def _without_warnings_key(src: Path, dst: Path) -> None:
    """Rewrite a model file as one written before models recorded warnings."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_STORED) as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "__model__.json.npy":
                doc = json.loads(bytes(np.load(io.BytesIO(data))).decode())
                doc.pop("warnings")
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.frombuffer(
                    json.dumps(doc).encode(), np.uint8))
                data = buf.getvalue()
            zout.writestr(item, data)


def test_warnings_round_trip_and_show_in_info(few_map, tmp_path, capsys):
    from hierloc.cli import main

    path = few_map.save(tmp_path / "few.hmap")
    back = HierarchicalMap.load(path)
    assert back.warnings == few_map.warnings and back.warnings
    assert main(["info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == few_map.warnings
    assert main(["info", str(path)]) == 0
    shown = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("warning: ")]
    assert shown == [f"warning: {w}" for w in few_map.warnings]
    old = tmp_path / "old.hmap"
    _without_warnings_key(path, old)
    assert HierarchicalMap.load(old).warnings == []


def test_build_cli_prints_warnings_to_stderr(office, tmp_path, capsys):
    from hierloc.cli import main

    office.select(np.arange(0, 80, 10)).write(tmp_path / "few")
    out = tmp_path / "few.hmap"
    assert main(["build", str(tmp_path / "few"), "-o", str(out), "--size", "24x96"]) == 0
    cap = capsys.readouterr()
    assert "aspects" in cap.out and "warning: " not in cap.out
    lines = cap.err.strip().splitlines()
    assert lines and all(ln.startswith("warning: ") for ln in lines)
    assert lines == [f"warning: {w}" for w in HierarchicalMap.load(out).warnings]
    assert any("only 8 frames" in ln for ln in lines)


def test_online_build_gives_the_same_warnings(office):
    from hierloc.online import build_online

    hm, _ = build_online(subset(office, np.arange(0, 80, 10)), seed=0)
    assert has(hm.warnings, "only 8 frames")
    assert hm.warnings == map_warnings(hm)
