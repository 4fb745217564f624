"""``hierloc import-bag``: a ROS 1 or ROS 2 bag into a dataset folder (docs/rosbag.md).

The library side is :func:`hierloc.data.rosbag.import_bag`; this module only parses the
arguments and prints the one-line summary.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hierloc.cli.args import int_at_least

__all__ = ["register"]


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--max-gap must be a number of seconds, got "
                                         f"{text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"--max-gap must be a finite number >= 0, got {v:g}")
    return v


def cmd_import_bag(args) -> int:
    from hierloc.data.rosbag import import_bag

    res = import_bag(args.bag, args.out, args.image_topic, odom_topic=args.odom_topic,
                     pose_topic=args.pose_topic, every=args.every, max_gap=args.max_gap,
                     calibration=args.calibration, split=args.split,
                     progress=sys.stderr.isatty())
    print(res.summary())
    return 0


def register(sub) -> None:
    """Add ``import-bag`` to the sub-command action ``sub``."""
    from hierloc.data.rosbag import DEFAULT_MAX_GAP

    c = sub.add_parser(
        "import-bag", help="images, odometry and ground truth of a ROS bag into a dataset",
        description=(
            "Read a ROS 1 .bag file or a ROS 2 bag (its folder, or its .db3 or .mcap file) "
            "with the rosbags library (pip install hierloc[rosbag]) and write every N-th "
            "message of the image topic (sensor_msgs/Image in mono8, mono16, rgb8, bgr8 and "
            "related encodings, or sensor_msgs/CompressedImage) as a PNG image of a new "
            "dataset folder OUT.  frames.csv gets t (the image's header stamp in seconds), "
            "odom_x, odom_y, odom_theta from a nav_msgs/Odometry topic and x, y, theta from a "
            "geometry_msgs/PoseStamped or nav_msgs/Odometry topic (the yaw of the "
            "quaternion), each from the message whose stamp is nearest the image's within "
            "--max-gap; an image without such a message is dropped and counted in the "
            "summary.  A missing topic, one of the wrong type or a damaged bag is one error "
            "line, and nothing is written (docs/rosbag.md)."),
        epilog=("examples:\n"
                "  hierloc import-bag run1.bag run1 --image-topic /camera/image_raw "
                "--odom-topic /odom --pose-topic /vicon/pose\n"
                "  hierloc import-bag run2/ run2-test --image-topic /omni/image/compressed "
                "--odom-topic /odom --split test --every 3"))
    c.add_argument("bag", type=Path,
                   help="ROS 1 .bag file, or ROS 2 bag folder (sqlite3 or mcap storage)")
    c.add_argument("out", type=Path,
                   help="dataset folder to write (replaced if it is a dataset hierloc wrote)")
    c.add_argument("--image-topic", required=True, metavar="TOPIC",
                   help="topic of sensor_msgs/Image or sensor_msgs/CompressedImage messages")
    c.add_argument("--odom-topic", default=None, metavar="TOPIC",
                   help="topic of nav_msgs/Odometry messages for the odom_* columns (default: "
                        "no odometry)")
    c.add_argument("--pose-topic", default=None, metavar="TOPIC",
                   help="ground-truth topic of geometry_msgs/PoseStamped (or "
                        "PoseWithCovarianceStamped) or nav_msgs/Odometry messages for the x, "
                        "y, theta columns (default: no ground truth)")
    c.add_argument("--every", type=int_at_least("--every", 1), default=1, metavar="N",
                   help="keep every N-th image message, N >= 1 (default %(default)s: every "
                        "image)")
    c.add_argument("--max-gap", type=_seconds, default=DEFAULT_MAX_GAP, metavar="S",
                   help="largest time in seconds between an image and the odometry or pose "
                        "message matched to it; images without one are dropped (default "
                        "%(default)s)")
    c.add_argument("--calibration", type=Path, default=None, metavar="FILE",
                   help="the camera's calibration as for import-video: a catadioptric JSON "
                        "file or an OCamCalib calib_results.txt (docs/DATASET.md, 'Camera "
                        "models'); default: the images are panoramas")
    c.add_argument("--split", choices=("train", "test"), default=None,
                   help="write a split column with this value for every frame, train or test "
                        "(default: no column, so every frame is train)")
    c.set_defaults(func=cmd_import_bag)
