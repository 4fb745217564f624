"""``hierloc import-bag``: ROS 1 and ROS 2 bags written with ``rosbags`` from a simulated run
import to datasets that ``check`` accepts, with the same images, poses and odometry, and
``build`` + ``localize`` on them give the results of the folder the bags were made from."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from hierloc._util import HierlocError  # noqa: E402
from hierloc.cli import main  # noqa: E402
from hierloc.data import read_dataset, read_frames  # noqa: E402
from hierloc.data.rosbag import decode_image, import_bag, match_nearest, quaternion_yaw  # noqa: E402

BASE_NS = 1_700_000_000 * 10**9          # a plausible epoch: stamps are never 0 here
ODOM_LAG, POSE_LAG = 0.013, -0.021       # seconds between an image and its odometry / pose


def run_cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class BagMaker:
    """Writes ROS 1 or ROS 2 bags of images, odometry and poses with the rosbags writers."""

    def __init__(self, path: Path, ros: int, storage: str = "sqlite3"):
        self.ros = ros
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        if ros == 1:
            self.w = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.conns = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def _t(self, name):
        return self.ts.types[name]

    def header(self, ns):
        time = self._t("builtin_interfaces/msg/Time")(sec=int(ns // 10**9),
                                                       nanosec=int(ns % 10**9))
        kw = {"seq": 0} if self.ros == 1 else {}
        return self._t("std_msgs/msg/Header")(stamp=time, frame_id="base", **kw)

    def write(self, topic, msgtype, msg, bag_ns):
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.ts)
        ser = self.ts.serialize_ros1 if self.ros == 1 else self.ts.serialize_cdr
        self.w.write(self.conns[topic], int(bag_ns), ser(msg, msgtype))

    def image(self, topic, img, ns, bag_ns, compressed=False, encoding=None):
        if compressed:
            ok, buf = cv2.imencode(".png", img)
            assert ok
            msg = self._t("sensor_msgs/msg/CompressedImage")(
                header=self.header(ns), format="png", data=buf.ravel())
            self.write(topic, "sensor_msgs/msg/CompressedImage", msg, bag_ns)
            return
        h, w = img.shape[:2]
        ch = 1 if img.ndim == 2 else img.shape[2]
        enc = encoding or {1: "mono8", 3: "bgr8"}[ch]
        data = np.ascontiguousarray(img).view(np.uint8).ravel()
        msg = self._t("sensor_msgs/msg/Image")(
            header=self.header(ns), height=h, width=w, encoding=enc, is_bigendian=0,
            step=w * ch * img.dtype.itemsize, data=data)
        self.write(topic, "sensor_msgs/msg/Image", msg, bag_ns)

    def _pose(self, x, y, th):
        T = self._t
        return T("geometry_msgs/msg/Pose")(
            position=T("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0),
            orientation=T("geometry_msgs/msg/Quaternion")(
                x=0.0, y=0.0, z=float(np.sin(th / 2)), w=float(np.cos(th / 2))))

    def odometry(self, topic, x, y, th, ns, bag_ns):
        T = self._t
        zero3 = T("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0)
        msg = T("nav_msgs/msg/Odometry")(
            header=self.header(ns), child_frame_id="base_link",
            pose=T("geometry_msgs/msg/PoseWithCovariance")(pose=self._pose(x, y, th),
                                                           covariance=np.zeros(36)),
            twist=T("geometry_msgs/msg/TwistWithCovariance")(
                twist=T("geometry_msgs/msg/Twist")(linear=zero3, angular=zero3),
                covariance=np.zeros(36)))
        self.write(topic, "nav_msgs/msg/Odometry", msg, bag_ns)

    def pose(self, topic, x, y, th, ns, bag_ns):
        msg = self._t("geometry_msgs/msg/PoseStamped")(header=self.header(ns),
                                                       pose=self._pose(x, y, th))
        self.write(topic, "geometry_msgs/msg/PoseStamped", msg, bag_ns)


def write_run_bag(path, ros, images, t, poses, odom, compressed, storage="sqlite3"):
    """A bag of one run: images at ``t``, odometry ``ODOM_LAG`` and poses ``POSE_LAG`` s
    away from each image, and between two images a decoy odometry and pose message with
    other values, farther from either image than the true ones (nearest-stamp matching must
    skip them).  Bag (receive) times trail the stamps by 3 ms."""
    ns = BASE_NS + np.round(np.asarray(t) * 1e9).astype(np.int64)
    lag = 3_000_000
    with BagMaker(path, ros, storage) as b:
        events = []
        for i in range(len(ns)):
            events.append((ns[i], "img", i))
            events.append((ns[i] + int(ODOM_LAG * 1e9), "odom", i))
            events.append((ns[i] + int(POSE_LAG * 1e9), "pose", i))
            if i + 1 < len(ns):
                mid = (ns[i] + ns[i + 1]) // 2
                events.append((mid, "odom-decoy", i))
                events.append((mid + 1, "pose-decoy", i))
        for stamp, kind, i in sorted(events):
            if kind == "img":
                b.image("/cam/image", images[i], stamp, stamp + lag, compressed=compressed)
            elif kind == "odom":
                b.odometry("/odom", *odom[i], stamp, stamp + lag)
            elif kind == "pose":
                b.pose("/truth", *poses[i], stamp, stamp + lag)
            elif kind == "odom-decoy":
                b.odometry("/odom", 99.0, -99.0, 0.5, stamp, stamp + lag)
            else:
                b.pose("/truth", -99.0, 99.0, -0.5, stamp, stamp + lag)
    return path


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A small simulated run written as a dataset folder, with its images as written."""
    from hierloc.sim import simulate

    root = tmp_path_factory.mktemp("bagsrc")
    src = root / "src"
    simulate("rooms", seed=0, n_train=40, n_test=10).write(src)
    ds = read_frames(src)
    imgs = [cv2.imread(str(src / p), cv2.IMREAD_UNCHANGED) for p in ds.image_paths]
    return root, src, ds, imgs


@pytest.fixture(scope="module")
def source_results(source):
    """``build`` + ``localize`` (hierarchy and filter) on the source folder itself."""
    root, src, _, _ = source
    model = root / "src.hmap"
    assert main(["build", str(src), "-o", str(model), "--seed", "0"]) == 0
    out = {}
    for method in ("hierarchy", "filter"):
        out[method] = root / f"src-{method}.csv"
        assert main(["localize", str(model), str(src), "--method", method,
                     "-o", str(out[method])]) == 0
    return model, out


def _model_arrays(path):
    """Every array of a model file but its JSON document (which names the dataset)."""
    with np.load(path, allow_pickle=False) as z:
        return {n: z[n] for n in z.files if n != "__model__.json"}


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


CASES = {
    "ros1-raw": dict(ros=1, compressed=False, storage=None, suffix=".bag"),
    "ros2-compressed-sqlite3": dict(ros=2, compressed=True, storage="sqlite3", suffix=""),
    "ros2-raw-mcap": dict(ros=2, compressed=False, storage="mcap", suffix=""),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bag_roundtrip_build_localize(case, source, source_results, tmp_path, capsys):
    root, src, ds, imgs = source
    spec = CASES[case]
    n_train = int((ds.split == "train").sum())
    parts = {"train": np.arange(n_train), "test": np.arange(n_train, len(ds))}
    imported = {}
    for split, rows in parts.items():
        bag = write_run_bag(tmp_path / f"{split}{spec['suffix']}", spec["ros"],
                            [imgs[i] for i in rows], ds.t[rows], ds.poses[rows],
                            ds.odometry[rows], spec["compressed"], spec["storage"] or "sqlite3")
        out = tmp_path / f"ds-{split}"
        rc, stdout, err = run_cli(capsys, "import-bag", bag, out, "--image-topic", "/cam/image",
                                  "--odom-topic", "/odom", "--pose-topic", "/truth",
                                  "--split", split)
        assert rc == 0, err
        assert f"{rows.size} frames from {rows.size} images" in stdout
        assert f"matched {rows.size}/{rows.size}" in stdout and "dropped" not in stdout
        rc, stdout, err = run_cli(capsys, "check", out)
        assert rc == 0, err
        assert f"{split}: {rows.size}" in stdout
        got = read_frames(out)
        # images: the very pixels (raw messages and lossless PNG alike)
        for j, i in enumerate(rows):
            back = cv2.imread(str(out / got.image_paths[j]), cv2.IMREAD_UNCHANGED)
            assert back.dtype == imgs[i].dtype and np.array_equal(back, imgs[i])
        np.testing.assert_allclose(got.t, ds.t[rows] + BASE_NS / 1e9, rtol=0, atol=2e-6)
        np.testing.assert_allclose(got.poses[:, :2], ds.poses[rows, :2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(wrap(got.poses[:, 2] - ds.poses[rows, 2]), 0, atol=1e-12)
        np.testing.assert_allclose(got.odometry[:, :2], ds.odometry[rows, :2], rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(wrap(got.odometry[:, 2] - ds.odometry[rows, 2]), 0,
                                   atol=1e-12)
        assert got.columns["bag_message"] == [str(j) for j in range(rows.size)]
        imported[split] = out

    model = tmp_path / "bag.hmap"
    assert main(["build", str(imported["train"]), "-o", str(model), "--seed", "0"]) == 0
    a = _model_arrays(source_results[0])
    b = _model_arrays(model)
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        if np.issubdtype(a[k].dtype, np.floating):
            np.testing.assert_allclose(b[k], a[k], rtol=1e-9, atol=1e-12, err_msg=k)
        else:
            assert np.array_equal(a[k], b[k]), k
    for method, ref in source_results[1].items():
        res = tmp_path / f"bag-{method}.csv"
        assert main(["localize", str(model), str(imported["test"]), "--method", method,
                     "-o", str(res)]) == 0
        want, have = _csv(ref), _csv(res)
        assert want[0] == have[0] and len(want) == len(have) == 1 + parts["test"].size
        for r_want, r_have in zip(want[1:], have[1:], strict=True):
            # frame: a row of the test folder here, of the whole source folder there
            assert int(r_want[0]) == int(r_have[0]) + n_train
            assert r_want[1:] == r_have[1:]


def _tiny_bag(path, ros=1, n=9, odom_every=1, zero_pose_stamps=False, encoding=None,
              images=None):
    """A small bag: ``n`` images 0.1 s apart, odometry for every ``odom_every``-th image."""
    rng = np.random.default_rng(3)
    imgs = images if images is not None else [
        rng.integers(0, 256, size=(6, 16), dtype=np.uint8) for _ in range(n)]
    with BagMaker(path, ros) as b:
        for i, img in enumerate(imgs):
            ns = BASE_NS + i * 100_000_000
            b.image("/cam", img, ns, ns, encoding=encoding)
            if i % odom_every == 0:
                b.odometry("/odom", i, -i, 0.1 * i, ns + 5_000_000, ns + 5_000_000)
            stamp = 0 if zero_pose_stamps else ns - 4_000_000
            b.pose("/pose", 2 * i, 3 * i, -0.2 * i, stamp, ns - 4_000_000)
    return path, imgs


def test_every_and_fallback_to_bag_time(tmp_path):
    """--every keeps messages 0, N, 2N, ...; poses with a zero stamp are matched by the
    bag's receive time."""
    bag, imgs = _tiny_bag(tmp_path / "a.bag", zero_pose_stamps=True)
    res = import_bag(bag, tmp_path / "ds", "/cam", odom_topic="/odom", pose_topic="/pose",
                     every=3)
    assert (res.images, res.frames, res.dropped) == (9, 3, 0)
    ds = read_dataset(tmp_path / "ds", size=None)
    assert ds.columns["bag_message"] == ["0", "3", "6"]
    np.testing.assert_allclose(ds.poses, [[2 * i, 3 * i, -0.2 * i] for i in (0, 3, 6)],
                               atol=1e-12)
    np.testing.assert_allclose(ds.odometry, [[i, -i, 0.1 * i] for i in (0, 3, 6)], atol=1e-12)
    for j, i in enumerate((0, 3, 6)):
        assert np.array_equal(cv2.imread(str(tmp_path / "ds" / ds.image_paths[j]),
                                         cv2.IMREAD_UNCHANGED), imgs[i])
    assert res.summary().startswith(f"wrote {tmp_path / 'ds'}: 3 frames from 9 images of "
                                    "/cam (every 3rd)")


def test_unmatched_images_are_dropped(tmp_path):
    """Images with no odometry within --max-gap are dropped and counted; the rest keep
    consecutive file names and their own pixels."""
    bag, imgs = _tiny_bag(tmp_path / "a", ros=2, odom_every=2)
    res = import_bag(bag, tmp_path / "ds", "/cam", odom_topic="/odom", max_gap=0.02)
    assert (res.candidates, res.odom_matched, res.frames, res.dropped) == (9, 5, 5, 4)
    assert "4 frames dropped (no match within 0.02 s)" in res.summary()
    ds = read_dataset(tmp_path / "ds", size=None)
    assert ds.columns["bag_message"] == ["0", "2", "4", "6", "8"]
    assert sorted(p.name for p in (tmp_path / "ds" / "images").iterdir()) == [
        f"{j:06d}.png" for j in range(5)]
    for j, i in enumerate(range(0, 9, 2)):
        assert np.array_equal(cv2.imread(str(tmp_path / "ds" / ds.image_paths[j]),
                                         cv2.IMREAD_UNCHANGED), imgs[i])
    # 5 ms apart: a gap of 4 ms drops them all, which is an error, not an empty dataset
    with pytest.raises(HierlocError, match="within --max-gap 0.004 s"):
        import_bag(bag, tmp_path / "ds2", "/cam", odom_topic="/odom", max_gap=0.004)
    assert not (tmp_path / "ds2").exists()


def test_raw_encodings(tmp_path):
    """rgb8 and bgr8 give the same BGR image; mono16 keeps 16 bits; others are refused."""
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]

    def msg(arr, enc, step_pad=0, big=0):
        h, w = arr.shape[:2]
        row = arr.reshape(h, -1).view(np.uint8)
        if big:
            row = arr.astype(">u2").reshape(h, -1).view(np.uint8)
        row = np.hstack([row, np.zeros((h, step_pad), np.uint8)])
        return Image(header=None, height=h, width=w, encoding=enc, is_bigendian=big,
                     step=row.shape[1], data=row.ravel())

    t = "sensor_msgs/msg/Image"
    assert np.array_equal(decode_image(msg(bgr, "bgr8"), t, "m"), bgr)
    assert np.array_equal(decode_image(msg(np.ascontiguousarray(bgr[:, :, ::-1]), "rgb8", 3),
                                       t, "m"), bgr)
    m16 = rng.integers(0, 65536, size=(4, 6), dtype=np.uint16)
    assert np.array_equal(decode_image(msg(m16, "mono16"), t, "m"), m16)
    assert np.array_equal(decode_image(msg(m16, "mono16", big=1), t, "m"), m16)
    with pytest.raises(HierlocError, match="encoding 'yuv422' is not supported"):
        decode_image(msg(bgr[:, :, :2].copy(), "yuv422"), t, "m")
    short = msg(bgr, "bgr8")
    short.data = short.data[:-5]
    with pytest.raises(HierlocError, match="needs 21 bytes a row"):
        decode_image(short, t, "m")


def test_mono16_bag_and_size_change(tmp_path):
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 65536, size=(6, 16), dtype=np.uint16) for _ in range(3)]
    bag, _ = _tiny_bag(tmp_path / "a.bag", images=imgs, encoding="mono16")
    import_bag(bag, tmp_path / "ds", "/cam")
    ds = read_frames(tmp_path / "ds")
    assert ds.poses is None and ds.odometry is None
    for j in range(3):
        back = cv2.imread(str(tmp_path / "ds" / ds.image_paths[j]), cv2.IMREAD_UNCHANGED)
        assert back.dtype == np.uint16 and np.array_equal(back, imgs[j])
    bad = imgs[:2] + [rng.integers(0, 65536, size=(6, 17), dtype=np.uint16)]
    bag2, _ = _tiny_bag(tmp_path / "b.bag", images=bad, encoding="mono16")
    with pytest.raises(HierlocError, match="message 2: image is 17x6, the first is 16x6"):
        import_bag(bag2, tmp_path / "ds2", "/cam")
    assert not (tmp_path / "ds2").exists()


def test_match_nearest_and_yaw():
    idx, ok = match_nearest(np.array([0, 10, 14, 15, 40]), np.array([30, 0, 20, 10]), 5)
    # 15 is equally near 10 and 20: the earlier wins; 40 is 10 from 30
    assert idx.tolist() == [1, 3, 3, 3, 0] and ok.tolist() == [True, True, True, True, False]
    idx, ok = match_nearest(np.array([1, 2]), np.array([], dtype=np.int64), 5)
    assert idx.tolist() == [-1, -1] and not ok.any()
    th = np.linspace(-3.1, 3.1, 13)
    np.testing.assert_allclose(quaternion_yaw(0 * th, 0 * th, np.sin(th / 2), np.cos(th / 2)),
                               th, atol=1e-12)
    # a pitched and yawed pose: yaw of the rotation matrix, atan2(R10, R00)
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("ZYX", [0.7, 0.3, -0.2]).as_quat()      # x, y, z, w
    np.testing.assert_allclose(quaternion_yaw(*q), 0.7, atol=1e-12)


def test_errors_one_line_nothing_written(tmp_path, capsys):
    bag, _ = _tiny_bag(tmp_path / "a.bag")
    out = tmp_path / "out"
    cases = [
        (["--image-topic", "/nope"], "no such topic; the bag has: /cam (sensor_msgs/msg/Image), "
                                     "/odom (nav_msgs/msg/Odometry), /pose "
                                     "(geometry_msgs/msg/PoseStamped)"),
        (["--image-topic", "/odom"], "--image-topic /odom has type nav_msgs/msg/Odometry, "
                                     "expected sensor_msgs/msg/Image or"),
        (["--image-topic", "/cam", "--pose-topic", "/cam"], "the same topic as --image-topic"),
        (["--image-topic", "/cam", "--odom-topic", "/missing"], "--odom-topic /missing: no such"),
    ]
    for extra, msg in cases:
        rc, stdout, err = run_cli(capsys, "import-bag", bag, out, *extra)
        assert rc == 2 and msg in err and err.count("\n") == 1, err
        assert not out.exists()
    # a truncated ROS 1 bag, a ROS 2 bag whose database is cut short, a missing bag
    data = bag.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    bag2, _ = _tiny_bag(tmp_path / "r2", ros=2)
    db = next(bag2.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:1500])
    for b in (cut, bag2, tmp_path / "missing.bag", tmp_path):
        rc, stdout, err = run_cli(capsys, "import-bag", b, out, "--image-topic", "/cam")
        assert rc == 2 and err.startswith("hierloc: error: ") and err.count("\n") == 1, err
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]
    assert "damaged" in run_cli(capsys, "import-bag", cut, out, "--image-topic", "/cam")[2]
    # a folder of the user's is not replaced; an earlier import is (as import-video does)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    rc, _, err = run_cli(capsys, "import-bag", bag, mine, "--image-topic", "/cam")
    assert rc == 2 and (mine / "notes.txt").read_text() == "keep"
    import_bag(bag, out, "/cam", every=2)
    assert import_bag(bag, out, "/cam", every=3).frames == 3
    assert len(read_frames(out)) == 3
