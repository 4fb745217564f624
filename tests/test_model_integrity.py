"""Model integrity (issue 9, item 2): a save killed midway leaves the previous model intact.

``HierarchicalMap.save`` (hierloc.hmap; atomic writing from hierloc._util.atomic_file) writes
a temporary file beside the model and renames it over the model only when complete.  Here a
real child process saves a different model over an existing file and is SIGKILLed -- no
Python clean-up runs -- at two points: in the middle of writing the archive, and after the
archive is complete but before the rename.  Afterwards the old file is byte for byte what it
was, loads and verifies (checksums, version), and the temporary file left behind is neither
named like a model nor taken for one.

Checksum and version verification on load are tested in tests/test_hmap.py
(``test_load_errors``) and, through every command, in tests/test_hostile.py (cases
``model_checksum``, ``model_bit_flip``, ``model_newer_version``).
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hierloc import HierlocError
from hierloc.hmap import HierarchicalMap

CHILD = textwrap.dedent("""
    import os, sys, time, zipfile
    from pathlib import Path
    from hierloc.hmap import HierarchicalMap

    src, dst, marker, point = sys.argv[1:5]
    m = HierarchicalMap.load(src)
    m.info = {**m.info, "dataset": "the new model"}

    def pause():
        Path(marker).write_text(str(os.getpid()))
        while True:
            time.sleep(1)

    if point == "mid-archive":
        real = zipfile.ZipFile.writestr
        count = [0]

        def writestr(self, *a, **k):
            real(self, *a, **k)
            count[0] += 1
            if count[0] == 4:          # the JSON document and three arrays are in the file
                self.fp.flush()
                pause()

        zipfile.ZipFile.writestr = writestr
    else:                              # "before-rename": the archive is complete
        real_replace = os.replace

        def replace(a, b, *args, **kw):
            if str(b) == dst:
                pause()
            return real_replace(a, b, *args, **kw)

        os.replace = replace
    m.save(dst)
    print("finished")
""")


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("point", ["mid-archive", "before-rename"])
def test_killed_save_leaves_previous_model(point, rooms_map, tmp_path):
    dst = tmp_path / "m.hmap"
    dst.write_bytes(rooms_map.read_bytes())
    old_sha = _sha(dst)
    marker = tmp_path / "paused"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(rooms_map), str(dst),
                             str(marker), point], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the child never reached the pause point"
            time.sleep(0.02)
        temps = [p for p in tmp_path.iterdir() if p.name.startswith(".m.hmap.")]
        assert len(temps) == 1 and temps[0].stat().st_size > 0   # a save is under way
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert b"finished" not in proc.stdout.read()

    # the previous model: the same bytes, and it loads and verifies
    assert _sha(dst) == old_sha
    m = HierarchicalMap.load(dst)
    assert m.info["dataset"] != "the new model"
    assert m.n_aspects == HierarchicalMap.load(rooms_map).n_aspects

    # what the killed save left is a hidden temporary file, not a model name
    left = sorted(p.name for p in tmp_path.iterdir() if p.name not in ("m.hmap", "paused"))
    assert len(left) == 1 and left[0].startswith(".m.hmap.") and left[0].endswith(".tmp")
    assert not [p for p in tmp_path.glob("*.hmap") if p.name != "m.hmap"]
    stray = tmp_path / left[0]
    if point == "mid-archive":
        with pytest.raises(HierlocError, match="unreadable or truncated"):
            HierarchicalMap.load(stray)
    else:   # complete, but nothing ever reads it in place of m.hmap
        assert HierarchicalMap.load(stray).info["dataset"] == "the new model"

    # the next save over the same file works beside the stray file
    m.info = {**m.info, "dataset": "saved again"}
    m.save(dst)
    assert HierarchicalMap.load(dst).info["dataset"] == "saved again"
