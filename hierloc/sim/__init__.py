"""Simulated panoramic worlds, paths, odometry and image perturbations.

Synthetic stand-ins, with exact ground truth, for the experiments of Štivec et al.
Sec. 3 (office, outdoor and campus paths with loops; localization under
occlusion, Sec. 3.2) and Jogan et al. Sec. 4 (an indoor environment of rooms).

    from hierloc.sim import simulate, render_panorama, occlude
    run = simulate("office", seed=0)          # train rows first, then test rows
    run.images, run.poses, run.odometry, run.split, run.kidnapped
    run.write("data/office")                  # a dataset folder (docs/DATASET.md)
    simulate("campus", kidnaps=3, catadioptric=True)
    img, mask = occlude(run.images[0], 0.3, rng=0, fill="noise")

Worlds: ``office``, ``outdoor``, ``campus``, ``rooms`` (``get_world``), generated ones
``indoor-N``, ``outdoor-N``, ``mixed-N`` for any integer N (``families.py``; tune on some
numbers, report on others), or your own
``World(walls=[Wall(...)], objects=[Box(...), Cylinder(...)], route=[...])``.

    run = simulate("indoor-3", seed=0, capture="sparse")   # frames ~1 m apart
    run = simulate("mixed--2", capture="tour")            # a few panoramas per region
    run = simulate("office", train_occluders=0.3, relight="side")  # sim.conditions
"""

from hierloc.sim.catalog import get_world, world_names
from hierloc.sim.conditions import OCCLUDER_SHARE, RELIGHTS, simulate
from hierloc.sim.families import FAMILIES, family_world, parse_world_name
from hierloc.sim.paths import (
    CAPTURES,
    OdometryNoise,
    PathParams,
    SimRun,
    dead_reckon,
    route_poses,
    tour_positions,
    wrap_angle,
)
from hierloc.sim.perturb import illuminate, occlude
from hierloc.sim.render import (
    LAYERS,
    Catadioptric,
    render_batch,
    render_catadioptric,
    render_catadioptric_batch,
    render_panorama,
)
from hierloc.sim.textures import TEXTURE_KINDS, make_texture
from hierloc.sim.world import (
    WORLD_NAMES,
    Box,
    Camera,
    Cylinder,
    Polygon,
    Wall,
    World,
)

__all__ = [
    "CAPTURES",
    "OCCLUDER_SHARE",
    "RELIGHTS",
    "FAMILIES",
    "family_world",
    "parse_world_name",
    "tour_positions",
    "OdometryNoise",
    "PathParams",
    "SimRun",
    "dead_reckon",
    "route_poses",
    "simulate",
    "world_names",
    "wrap_angle",
    "LAYERS",
    "TEXTURE_KINDS",
    "WORLD_NAMES",
    "Box",
    "Camera",
    "Catadioptric",
    "Cylinder",
    "Polygon",
    "Wall",
    "World",
    "get_world",
    "illuminate",
    "make_texture",
    "occlude",
    "render_batch",
    "render_catadioptric",
    "render_catadioptric_batch",
    "render_panorama",
]
