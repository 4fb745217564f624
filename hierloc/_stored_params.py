"""The parameters a model file stores, read in the layout of the current parameter classes.

A model stores the parameters it was built with as plain JSON (``params`` of
:class:`hierloc.hmap.HierarchicalMap`: :meth:`hierloc.build.BuildParams.to_dict` for a batch
map, ``{"online": OnlineParams.to_dict()}`` for an online one).  When a parameter class is
split into nested groups, a model written before keeps its fields flat; :func:`upgrade_params`
moves them to their dotted place, so that an old model reports the parameters it was built
with in the layout a build writes now (``hierloc info``; the shipped model compares equal to
a fresh build).  The tables are plain data so that :mod:`hierloc.hmap` needs no import of the
parameter classes.

:data:`MOVED`: per stored group, old flat field -> its dotted path in the group now.
:data:`REMOVED`: per stored group, options that no longer exist -> the one behaviour kept; an
old model's value equal to it is dropped, another value is kept under its old name.
"""

from __future__ import annotations

__all__ = ["MOVED", "REMOVED", "upgrade_params"]

_ANNEAL = ("t0", "cooling", "t_min", "step", "momentum", "max_iter", "tol", "patience",
           "time_limit", "jitter")
_REVISIT = ("gap", "radius", "lag", "factor", "factor_max", "window", "shift_window",
            "heading_sigma_deg", "theta_scale")

MOVED: dict[str, dict[str, str]] = {
    # hierloc.aspects.AspectParams
    "aspects": {
        "noise": "noise.estimate", "noise_sigma": "noise.sigma",
        "rotation_deg": "noise.rotation_deg", "sequence_fraction": "noise.sequence_fraction",
        "assign_knn": "assign.knn", "assign_rounds": "assign.rounds",
        "tabu_iters": "tabu.iters", "tabu_patience": "tabu.patience",
        "tabu_tenure": "tabu.tenure",
    },
    # hierloc.topology.ForceParams
    "force": {
        **{name: f"anneal.{name}" for name in _ANNEAL},
        "merge_ratio": "merge.ratio", "merge_ref": "merge.ref", "merge_rounds": "merge.rounds",
    },
    # hierloc.online.OnlineParams (its own aspects, force, compass: the groups above)
    "online": {
        "global_dim": "global_space.dim", "compass_dim": "global_space.compass_dim",
        "compass_refresh": "global_space.compass_refresh",
        "stored_global_dim": "global_space.stored_dim",
        **{f"revisit_{name}": f"revisit.{name}" for name in _REVISIT},
    },
}

REMOVED: dict[str, dict[str, object]] = {
    "aspects": {"assign_truncate": "auto"},
    "online": {"robust": True, "revisit_priority": True},
}

#: the groups of this module found at the top of a batch map's params and inside "online"
_NESTS = ("aspects", "force")


def _move(group: dict, moved: dict, removed: dict) -> dict:
    out: dict = {}
    for key, value in group.items():
        if key in removed and value == removed[key]:
            continue
        path = moved.get(key)
        if path is None or isinstance(value, dict):     # current layout already
            out[key] = value
            continue
        *heads, last = path.split(".")
        cur = out
        for h in heads:
            cur = cur.setdefault(h, {})
        cur[last] = value
    return out


def _upgrade_group(name: str, group):
    if not isinstance(group, dict):
        return group
    out = _move(group, MOVED.get(name, {}), REMOVED.get(name, {}))
    if name == "online":
        out = _upgrade_nested(out)
    return out


def _upgrade_nested(params: dict) -> dict:
    return {k: (_upgrade_group(k, v) if k in _NESTS else v) for k, v in params.items()}


def upgrade_params(params):
    """``params`` of a model file (any layout) in the current layout (module docstring); a
    value that is not a dict is returned as it is."""
    if not isinstance(params, dict):
        return params
    out = _upgrade_nested(params)
    if "online" in out:
        out["online"] = _upgrade_group("online", out["online"])
    return out
