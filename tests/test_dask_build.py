"""``build_map`` with its independent parts on other processes or a Dask ``LocalCluster`` gives
the model of the local build, byte for byte (docs/dask.md)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    from hierloc.sim import simulate

    out = tmp_path_factory.mktemp("dask") / "office"
    simulate("office", seed=0, size=(16, 64), n_train=90, n_test=10).write(out)
    return out


def _bytes(path):
    return path.read_bytes()


def test_dask_local_cluster_builds_the_same_model(run_folder, tmp_path):
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.evaluate.executor import DaskExecutor

    ds = read_dataset(run_folder, size=(16, 64), split="train")
    local = build_map(ds, seed=3, progress=False)
    local.save(tmp_path / "local.hmap")
    two = build_map(ds, seed=3, workers=2, progress=False)
    two.save(tmp_path / "two.hmap")
    with DaskExecutor("local", workers=2, processes=False) as ex:
        dk = build_map(ds, seed=3, workers=2, progress=False, executor=ex)
    dk.save(tmp_path / "dask.hmap")
    assert _bytes(tmp_path / "two.hmap") == _bytes(tmp_path / "local.hmap")
    assert _bytes(tmp_path / "dask.hmap") == _bytes(tmp_path / "local.hmap")
    # the compass check did run on the cluster, with the local figures
    assert "compass_disagreement" in dk.info
    assert dk.info["compass_disagreement"] == local.info["compass_disagreement"]
    assert np.array_equal(dk.aspect_of_frame, local.aspect_of_frame)


def test_cli_build_with_dask_local_writes_the_same_bytes(run_folder, tmp_path, capsys):
    from hierloc.cli import main

    a, b = tmp_path / "a.hmap", tmp_path / "b.hmap"
    assert main(["build", str(run_folder), "-o", str(a), "--size", "16x64"]) == 0
    assert main(["build", str(run_folder), "-o", str(b), "--size", "16x64", "--dask", "local",
                 "--workers", "2"]) == 0
    assert _bytes(a) == _bytes(b)


def test_cli_refuses_dask_with_online_and_an_unreachable_scheduler(run_folder, tmp_path,
                                                                   capsys):
    from hierloc.cli import main

    out = tmp_path / "x.hmap"
    assert main(["build", str(run_folder), "-o", str(out), "--online", "--dask",
                 "local"]) == 2
    assert "--dask" in capsys.readouterr().err
    assert main(["build", str(run_folder), "-o", str(out), "--size", "16x64", "--dask",
                 "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot reach a Dask scheduler" in err
    assert not out.exists()
