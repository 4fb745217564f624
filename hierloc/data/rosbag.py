"""Import a ROS bag into a dataset folder (``docs/DATASET.md``; usage in ``docs/rosbag.md``).

Most robot logs are ROS bags; the sequences of omnidirectional images that Štivec et al.
(Sect. 2) map and Jogan et al. (Sect. 2) localize in, with their short-range odometry, come
as one image topic and one odometry topic of such a log.  :func:`import_bag` reads a ROS 1
``.bag`` file or a ROS 2 bag (a folder with ``metadata.yaml``, or its ``.db3`` / ``.mcap``
file) with the ``rosbags`` library (the optional extra ``hierloc[rosbag]``) and writes:

* every ``every``-th message of the image topic (``sensor_msgs/msg/Image`` in the encodings of
  :data:`RAW_ENCODINGS`, or ``sensor_msgs/msg/CompressedImage`` decoded with
  ``cv2.imdecode``) as a PNG file, in the order of the bag, streamed (one image in memory);
* ``t``: the image's header stamp in seconds (the bag's receive time where the stamp is 0);
* ``odom_x, odom_y, odom_theta`` from a ``nav_msgs/msg/Odometry`` topic and ``x, y, theta``
  from a ``geometry_msgs/msg/PoseStamped`` (or ``PoseWithCovarianceStamped``) or ``Odometry``
  topic: position, and the yaw of the orientation quaternion
  ``theta = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))``, taken from the message whose stamp is
  nearest the image's, if it is at most ``max_gap`` seconds away (default 0.05 s);
* ``bag_message``: the index of the image message on its topic, from 0.

An image without a message within ``max_gap`` on a requested topic is dropped (the summary
counts them): a dataset column holds a number in every row, and a frame without its pose
would be neither evaluable nor usable by the filter.  The folder is built beside ``out`` and
renamed into place at the end (:func:`hierloc._util.atomic_dir`), so an error leaves nothing.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from hierloc._util import HierlocError, atomic_dir, check_replaceable

__all__ = ["import_bag", "BagImport", "match_nearest", "quaternion_yaw", "decode_image",
           "IMAGE_TYPES", "POSE_TYPES", "ODOM_TYPES", "RAW_ENCODINGS", "DEFAULT_MAX_GAP"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
#: ground truth: a stamped pose, or the odometry message of an external tracker
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "nav_msgs/msg/Odometry")
#: dead reckoning: the robot's odometry (a stamped pose is accepted too)
ODOM_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped",
              "geometry_msgs/msg/PoseWithCovarianceStamped")
#: raw encodings read: ``name -> (channels, bytes per channel, channel order)``; ``8UC1`` and
#: ``16UC1`` are the OpenCV names of mono8 and mono16, ``8UC3`` is taken as bgr8
RAW_ENCODINGS = {
    "mono8": (1, 1, ""), "8uc1": (1, 1, ""), "mono16": (1, 2, ""), "16uc1": (1, 2, ""),
    "bgr8": (3, 1, "bgr"), "8uc3": (3, 1, "bgr"), "rgb8": (3, 1, "rgb"),
    "bgra8": (4, 1, "bgr"), "8uc4": (4, 1, "bgr"), "rgba8": (4, 1, "rgb"),
    "bgr16": (3, 2, "bgr"), "rgb16": (3, 2, "rgb"), "bgra16": (4, 2, "bgr"),
    "rgba16": (4, 2, "rgb"),
}
#: seconds: a camera at 10-30 Hz and odometry at 20-100 Hz leave at most a few tens of ms
#: between an image and the nearest odometry message
DEFAULT_MAX_GAP = 0.05


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise HierlocError("import-bag needs rosbags (pip install hierloc[rosbag])") from None
    return AnyReader, Stores, get_typestore


def quaternion_yaw(x, y, z, w) -> np.ndarray:
    """Yaw (rotation about the vertical axis, radians CCW in (-pi, pi]) of unit quaternions:
    ``atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))``, the heading of a ROS pose in the plane."""
    x, y, z, w = (np.asarray(v, dtype=np.float64) for v in (x, y, z, w))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def match_nearest(t_query, t_ref, max_gap) -> tuple[np.ndarray, np.ndarray]:
    """For every time of ``t_query``, the index into ``t_ref`` of the nearest time and
    whether it is at most ``max_gap`` away (same units; integers stay exact).

    Returns ``(index (n,), ok (n,) bool)``; ``index`` is -1 where ``t_ref`` is empty.  Of two
    equally near times the earlier wins; ``t_ref`` need not be sorted.
    """
    tq = np.asarray(t_query)
    tr = np.asarray(t_ref)
    n = tq.size
    if tr.size == 0:
        return np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=bool)
    order = np.argsort(tr, kind="stable")
    ts = tr[order]
    right = np.clip(np.searchsorted(ts, tq, side="left"), 0, ts.size - 1)
    left = np.clip(right - 1, 0, ts.size - 1)
    d_left = np.abs(tq - ts[left])
    d_right = np.abs(ts[right] - tq)
    pick = np.where(d_left <= d_right, left, right)
    gap = np.minimum(d_left, d_right)
    return order[pick].astype(np.int64), gap <= max_gap


def decode_image(msg, msgtype: str, where: str) -> np.ndarray:
    """The pixels of an image message as OpenCV stores them: (H, W) grey or (H, W, 3) BGR,
    uint8 or uint16 (an alpha channel is dropped).  ``where`` names the message in errors."""
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format)
        if "compresseddepth" in fmt.lower():
            raise HierlocError(f"{where}: compressed depth images ({fmt!r}) are not supported")
        buf = np.asarray(msg.data, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise HierlocError(f"{where}: cannot decode the compressed image (format {fmt!r})")
        if img.dtype not in (np.uint8, np.uint16):
            raise HierlocError(f"{where}: decoded image has pixel type {img.dtype}, expected "
                               "8 or 16 bits")
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]
        elif img.ndim == 3 and img.shape[2] == 1:
            img = img[:, :, 0]
        return np.ascontiguousarray(img)
    enc = str(msg.encoding)
    spec = RAW_ENCODINGS.get(enc.lower())
    if spec is None:
        raise HierlocError(f"{where}: image encoding {enc!r} is not supported (supported: "
                           "mono8, mono16, bgr8, rgb8, bgra8, rgba8, bgr16, rgb16, 8UC1, "
                           "16UC1)")
    ch, nbytes, order = spec
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    row = w * ch * nbytes
    if h < 1 or w < 1:
        raise HierlocError(f"{where}: empty image ({w}x{h})")
    if step < row or data.size < step * (h - 1) + row:
        raise HierlocError(f"{where}: {enc} image of {w}x{h} needs {row} bytes a row and "
                           f"{step * (h - 1) + row} in all; the message has step {step} and "
                           f"{data.size} bytes")
    if data.size < step * h:                 # a last row without its padding
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = data[: step * h].reshape(h, step)[:, :row]
    if nbytes == 2:
        dt = np.dtype(">u2" if int(msg.is_bigendian) else "<u2")
        px = np.ascontiguousarray(rows).view(dt).astype(np.uint16)
    else:
        px = rows
    img = px.reshape(h, w, ch)
    if ch == 1:
        return np.ascontiguousarray(img[:, :, 0])
    img = img[:, :, :3]
    if order == "rgb":
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)


@dataclass
class BagImport:
    """What :func:`import_bag` wrote: ``frames`` rows of ``out`` from the ``images`` messages
    of ``image_topic`` (every ``every``-th kept, ``candidates`` of them), how many of those
    had an odometry / ground-truth message within ``max_gap`` s (None: topic not asked for),
    how many were dropped for lacking one, the time span of the frames written (seconds),
    and the largest gap of a match (seconds; None without pose topics)."""

    out: Path
    bag: Path
    image_topic: str
    images: int
    every: int
    candidates: int
    frames: int
    odom_topic: str | None
    odom_matched: int | None
    pose_topic: str | None
    pose_matched: int | None
    dropped: int
    max_gap: float
    t_first: float
    t_last: float
    largest_gap: float | None

    def summary(self) -> str:
        """One line: frames written, matches, drops and time span."""
        nth = "" if self.every == 1 else f" (every {_ordinal(self.every)})"
        parts = [f"wrote {self.out}: {self.frames} frames from {self.images} images of "
                 f"{self.image_topic}{nth}"]
        for what, topic, k in (("odometry", self.odom_topic, self.odom_matched),
                               ("ground truth", self.pose_topic, self.pose_matched)):
            if topic is not None:
                parts.append(f"{what} {topic} matched {k}/{self.candidates}")
        if self.dropped:
            parts.append(f"{self.dropped} frames dropped (no match within {self.max_gap:g} s)")
        if self.largest_gap is not None:
            parts.append(f"largest gap {self.largest_gap * 1e3:.1f} ms")
        parts.append(f"time span {self.t_last - self.t_first:.2f} s")
        return "; ".join(parts)


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or exc.__class__.__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _stamp_ns(msg, bag_ns: int) -> int:
    """The header stamp in nanoseconds; the bag's receive time where the stamp is 0 (a driver
    that does not stamp)."""
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return ns if ns != 0 else int(bag_ns)


def _pose_of(msg, msgtype: str) -> tuple[float, float, float, float, float, float, float]:
    pose = msg.pose if msgtype.endswith("PoseStamped") else msg.pose.pose
    p, q = pose.position, pose.orientation
    return float(p.x), float(p.y), float(p.z), float(q.x), float(q.y), float(q.z), float(q.w)


class _Stream:
    """The stamped planar poses of one topic, gathered while the bag is read."""

    def __init__(self, name: str, topic: str, msgtype: str):
        self.name, self.topic, self.msgtype = name, topic, msgtype
        self.t: list[int] = []
        self.v: list[tuple] = []

    def add(self, msg, bag_ns: int) -> None:
        self.t.append(_stamp_ns(msg, bag_ns))
        self.v.append(_pose_of(msg, self.msgtype))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_ns (m,), xy_theta (m, 3))`` in stamp order; non-finite values are refused."""
        t = np.asarray(self.t, dtype=np.int64)
        v = np.asarray(self.v, dtype=np.float64).reshape(-1, 7)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        if not np.isfinite(v).all():
            k = int(np.flatnonzero(~np.isfinite(v).all(axis=1))[0])
            raise HierlocError(f"{self.topic}: a message (stamp {t[k] / 1e9:.9f} s) holds a "
                               "non-finite position or orientation")
        theta = quaternion_yaw(v[:, 3], v[:, 4], v[:, 5], v[:, 6])
        return t, np.column_stack([v[:, 0], v[:, 1], theta])


def _topic_list(topics: dict) -> str:
    if not topics:
        return "the bag has no topics"
    return "the bag has: " + ", ".join(f"{k} ({v.msgtype})" for k, v in sorted(topics.items()))


def _connections(reader, topics: dict, topic: str, option: str, allowed: tuple[str, ...],
                 bag: Path):
    if topic not in topics:
        raise HierlocError(f"{bag}: {option} {topic}: no such topic; {_topic_list(topics)}")
    msgtype = topics[topic].msgtype
    if msgtype not in allowed:
        raise HierlocError(f"{bag}: {option} {topic} has type {msgtype}, expected "
                           f"{' or '.join(allowed)}")
    conns = [c for c in reader.connections if c.topic == topic]
    return conns, msgtype


def _check_bag_path(bag: Path) -> None:
    if not bag.exists():
        raise HierlocError(f"{bag}: bag not found")
    if bag.is_dir():
        if not (bag / "metadata.yaml").is_file():
            raise HierlocError(f"{bag}: not a ROS 2 bag folder (it has no metadata.yaml)")
        if bag.suffix == ".bag":
            raise HierlocError(f"{bag}: a ROS 2 bag folder whose name ends in .bag is read as "
                               "a ROS 1 file by rosbags; rename the folder")
    elif bag.suffix not in (".bag", ".db3", ".mcap"):
        raise HierlocError(f"{bag}: not a ROS bag (expected a ROS 1 .bag file, a ROS 2 bag "
                           "folder, or its .db3 or .mcap file)")


def _load_calibration(path):
    from hierloc.data.video import ImportCalibration

    return ImportCalibration(path)


def import_bag(
    bag: str | os.PathLike,
    out: str | os.PathLike,
    image_topic: str,
    *,
    odom_topic: str | None = None,
    pose_topic: str | None = None,
    every: int = 1,
    max_gap: float = DEFAULT_MAX_GAP,
    calibration: str | os.PathLike | None = None,
    split: str | None = None,
    progress: bool = False,
) -> BagImport:
    """Write messages ``0, every, 2*every, ...`` of ``image_topic`` of the ROS bag ``bag``
    (with odometry and ground truth matched to them) as the dataset folder ``out``.

    ``split`` (``train`` or ``test``) fills a ``split`` column (default: none, all frames
    train); ``calibration`` is the camera's calibration as for ``import-video``
    (:class:`~hierloc.data.video.ImportCalibration`: a catadioptric JSON file or an OCamCalib
    ``calib_results.txt``; default: the images are panoramas).  Returns a :class:`BagImport`.
    Nothing is written on an error: a bag that cannot be read, a missing topic or one of the
    wrong type, an unsupported image encoding, images of differing sizes, or no image left.
    """
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise HierlocError(f"--every: must be an integer >= 1, got {every!r}")
    every = int(every)
    if isinstance(max_gap, bool) or not isinstance(max_gap, (int, float, np.integer, np.floating)) \
            or not math.isfinite(max_gap) or max_gap < 0:
        raise HierlocError(f"--max-gap: must be a finite number of seconds >= 0, got "
                           f"{max_gap!r}")
    if split is not None and split not in ("train", "test"):
        raise HierlocError(f"--split: expected train or test, got {split!r}")
    asked = [(o, t) for o, t in (("--image-topic", image_topic), ("--odom-topic", odom_topic),
                                 ("--pose-topic", pose_topic)) if t is not None]
    seen: dict[str, str] = {}
    for opt, t in asked:
        if t in seen:
            raise HierlocError(f"{opt} {t}: the same topic as {seen[t]}")
        seen[t] = opt
    bag, out = Path(bag), Path(out)
    AnyReader, Stores, get_typestore = _rosbags()
    _check_bag_path(bag)
    cal = _load_calibration(calibration) if calibration is not None else None
    here_out = out.resolve()
    if here_out == bag.resolve() or here_out in bag.resolve().parents:
        raise HierlocError(f"{out}: is or holds the bag {bag}; writing there would replace it "
                           "(choose another output path)")
    check_replaceable(out, "dataset")        # before the bag is read: a refusal costs nothing
    max_gap_ns = int(round(float(max_gap) * 1e9))

    try:
        reader = AnyReader([bag], default_typestore=get_typestore(
            Stores.ROS1_NOETIC if bag.suffix == ".bag" else Stores.ROS2_HUMBLE))
        reader.open()
    except HierlocError:
        raise
    except Exception as exc:  # rosbags raises many kinds of error on a damaged file
        raise HierlocError(f"{bag}: cannot read the bag, it is damaged or not a ROS bag "
                           f"({_why(exc)})") from None
    try:
        with atomic_dir(out, "dataset") as tmp:
            res = _import(reader, bag, out, tmp, image_topic, odom_topic, pose_topic, every,
                          max_gap, max_gap_ns, cal, calibration, split, progress)
    finally:
        try:
            reader.close()
        except Exception:  # closing a damaged bag may fail again; the error is reported
            pass
    return res


def _messages(reader, conns, bag: Path) -> Iterator:
    it = reader.messages(connections=conns)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:  # a truncated chunk raises struct, zstd or sqlite errors
            raise HierlocError(f"{bag}: cannot read the bag, it is damaged or truncated "
                               f"({_why(exc)})") from None
        yield item


def _deserialize(reader, raw, msgtype: str, where: str):
    try:
        return reader.deserialize(raw, msgtype)
    except Exception as exc:  # a damaged message raises any error of the parser
        raise HierlocError(f"{where}: cannot decode the message ({_why(exc)})") from None


def _import(reader, bag, out, tmp, image_topic, odom_topic, pose_topic, every, max_gap,
            max_gap_ns, cal, calibration, split, progress) -> BagImport:
    topics = reader.topics
    img_conns, img_type = _connections(reader, topics, image_topic, "--image-topic",
                                       IMAGE_TYPES, bag)
    streams: dict[str, _Stream] = {}
    conns = list(img_conns)
    for name, topic, opt, allowed in (("odometry", odom_topic, "--odom-topic", ODOM_TYPES),
                                      ("ground truth", pose_topic, "--pose-topic", POSE_TYPES)):
        if topic is None:
            continue
        c, typ = _connections(reader, topics, topic, opt, allowed, bag)
        streams[name] = _Stream(name, topic, typ)
        conns += c
    by_topic = {s.topic: s for s in streams.values()}
    n_total = int(topics[image_topic].msgcount or 0)

    (tmp / "images").mkdir()
    stamps: list[int] = []
    msg_index: list[int] = []
    shape = None
    k = 0
    bar = tqdm(total=n_total or None, desc="importing", unit="img", disable=not progress,
               leave=False)
    try:
        for conn, bag_ns, raw in _messages(reader, conns, bag):
            if conn.topic != image_topic:
                s = by_topic[conn.topic]
                s.add(_deserialize(reader, raw, s.msgtype,
                                   f"{bag}: {s.topic} message {len(s.t)}"), bag_ns)
                continue
            bar.update(1)
            if k % every == 0:
                where = f"{bag}: {image_topic} message {k}"
                msg = _deserialize(reader, raw, img_type, where)
                img = decode_image(msg, img_type, where)
                if shape is None:
                    shape = img.shape
                    if cal is not None:
                        cal.check_image(img.shape[:2], f"images of {image_topic}")
                elif img.shape != shape:
                    raise HierlocError(
                        f"{where}: image is {img.shape[1]}x{img.shape[0]}"
                        f"{'' if img.ndim == 2 else ' colour'}, the first is "
                        f"{shape[1]}x{shape[0]}{'' if len(shape) == 2 else ' colour'} (all "
                        "must have one size and kind)")
                name = tmp / "images" / f"{len(stamps):06d}.png"
                ok, buf = cv2.imencode(".png", img)
                if not ok:
                    raise HierlocError(f"{where}: cannot encode the image as PNG")
                buf.tofile(str(name))
                stamps.append(_stamp_ns(msg, bag_ns))
                msg_index.append(k)
            k += 1
    finally:
        bar.close()
    if k == 0:
        raise HierlocError(f"{bag}: --image-topic {image_topic} has no messages")
    t_img = np.asarray(stamps, dtype=np.int64)
    n = t_img.size
    keep = np.ones(n, dtype=bool)
    values: dict[str, np.ndarray] = {}
    matched: dict[str, int] = {}
    gaps: list[np.ndarray] = []
    for name, s in streams.items():
        if not s.t:
            raise HierlocError(f"{bag}: the {name} topic {s.topic} has no messages")
        t_ref, v = s.arrays()
        idx, ok = match_nearest(t_img, t_ref, max_gap_ns)
        matched[name] = int(ok.sum())
        if not ok.any():
            nearest = np.abs(t_ref[idx] - t_img).min() / 1e9
            raise HierlocError(
                f"{bag}: no image of {image_topic} has a {name} message on {s.topic} within "
                f"--max-gap {max_gap:g} s (the nearest is {nearest:.3f} s away); raise "
                "--max-gap or check that the topics' clocks agree")
        keep &= ok
        values[name] = v[idx]
        gaps.append(np.abs(t_ref[idx] - t_img)[ok])
    if not keep.any():
        raise HierlocError(f"{bag}: no image of {image_topic} has both odometry and ground "
                           f"truth within --max-gap {max_gap:g} s; raise --max-gap")
    pos = np.flatnonzero(keep)
    # consecutive file names for the frames kept: k_new <= k_old, so no rename clobbers
    for j, i in enumerate(pos.tolist()):
        if j != i:
            os.replace(tmp / "images" / f"{i:06d}.png", tmp / "images" / f"{j:06d}.png")
    for i in np.flatnonzero(~keep).tolist():
        if i >= pos.size:
            (tmp / "images" / f"{i:06d}.png").unlink(missing_ok=True)
    t_sec = t_img[pos] / 1e9
    header = ["image", "t"]
    cols: list[list[str]] = [[f"images/{j:06d}.png" for j in range(pos.size)],
                             [repr(float(x)) for x in t_sec]]
    for name, names in (("ground truth", ("x", "y", "theta")),
                        ("odometry", ("odom_x", "odom_y", "odom_theta"))):
        if name in values:
            header += names
            cols += [[repr(float(x)) for x in values[name][pos, j]] for j in range(3)]
    if split is not None:
        header.append("split")
        cols.append([split] * pos.size)
    header.append("bag_message")
    cols.append([str(msg_index[i]) for i in pos.tolist()])
    with open(tmp / "frames.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(zip(*cols, strict=True))
    meta = {"name": out.name, "projection": "panoramic", "units": "m", "source": bag.name,
            "image_topic": image_topic}
    if odom_topic is not None:
        meta["odom_topic"] = odom_topic
    if pose_topic is not None:
        meta["pose_topic"] = pose_topic
    if streams:
        meta["max_gap"] = float(max_gap)
    if cal is not None:
        cal.write(tmp, meta)
    (tmp / "dataset.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return BagImport(
        out=out, bag=bag, image_topic=image_topic, images=k, every=every, candidates=n,
        frames=int(pos.size), odom_topic=odom_topic, odom_matched=matched.get("odometry"),
        pose_topic=pose_topic, pose_matched=matched.get("ground truth"),
        dropped=int(n - pos.size), max_gap=float(max_gap), t_first=float(t_sec[0]),
        t_last=float(t_sec[-1]),
        largest_gap=float(max(g.max() for g in gaps) / 1e9) if gaps else None)
