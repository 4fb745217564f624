"""Dataset folders (``docs/DATASET.md``) and panorama preprocessing.

Štivec et al. Sec. 2 and Jogan et al. Sec. 2.1 start from sequences of omnidirectional
images; this package reads and writes them in the project's folder format,
unwraps catadioptric images, and imports video files.

Recommended import: ``from hierloc.data import read_dataset, write_dataset``.
"""

from hierloc.data.dataset import (
    ODOM_COLUMNS,
    POSE_COLUMNS,
    Dataset,
    read_dataset,
    read_frames,
    write_dataset,
)
from hierloc.data.images import (
    DEFAULT_SIZE,
    Calibration,
    polar_maps,
    read_image,
    resize_panorama,
    to_grey_float,
    unwrap,
)
from hierloc.data.rosbag import import_bag
from hierloc.data.video import import_video

__all__ = [
    "DEFAULT_SIZE",
    "Calibration",
    "Dataset",
    "ODOM_COLUMNS",
    "POSE_COLUMNS",
    "polar_maps",
    "read_dataset",
    "read_frames",
    "read_image",
    "resize_panorama",
    "to_grey_float",
    "unwrap",
    "write_dataset",
    "import_video",
    "import_bag",
]
