"""The parameter classes of hierloc: small, documented without measurement history, and read
from old model files in their current layout.

- every dataclass whose name ends in ``Params``, in every module of ``hierloc``, has at most
  20 fields (a larger one is split into nested groups by method stage);
- no docstring in ``hierloc/`` quotes before/after figures (those live in
  ``evaluation/ablations/<option>/README.md`` and ``CHANGELOG.md``);
- :func:`hierloc._stored_params.upgrade_params` moves the flat fields of an old model's
  ``params`` to their nested place: an old record of the defaults becomes the current defaults;
- the dotted option of every ablation's ``run.py`` names a field of the current classes.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import importlib.util
import pkgutil
import re
from pathlib import Path

import pytest

import hierloc
from hierloc._stored_params import MOVED, REMOVED, upgrade_params

SRC = Path(hierloc.__file__).parent
ABLATIONS = SRC.parent / "evaluation" / "ablations"
MAX_FIELDS = 20


def _modules() -> list[str]:
    return sorted(m.name for m in pkgutil.walk_packages(hierloc.__path__, "hierloc.")
                  if m.name.rsplit(".", 1)[-1] != "__main__")


def _param_classes() -> dict[str, type]:
    out = {}
    for name in _modules():
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:          # an optional extra that is not installed
            if exc.name and exc.name.split(".")[0] == "hierloc":
                raise
            continue
        for key, value in vars(mod).items():
            if isinstance(value, type) and dataclasses.is_dataclass(value) and \
                    key.endswith("Params") and value.__module__ == name:
                out[f"{name}.{key}"] = value
    return out


PARAM_CLASSES = _param_classes()


def test_the_walk_finds_the_parameter_classes():
    names = {k.rsplit(".", 1)[-1] for k in PARAM_CLASSES}
    assert {"AspectParams", "ForceParams", "OnlineParams", "HomingParams", "BuildParams",
            "LocalizeParams", "CompassParams", "RevisitParams", "AnnealParams"} <= names


@pytest.mark.parametrize("name", sorted(PARAM_CLASSES))
def test_no_parameter_class_has_more_than_20_fields(name):
    fields = dataclasses.fields(PARAM_CLASSES[name])
    assert len(fields) <= MAX_FIELDS, (
        f"{name} has {len(fields)} fields; split it into nested groups by method stage")


# ---------------------------------------------------------------------------- docstrings

#: a figure quoted as a percentage
_PCT = re.compile(r"\d+(?:\.\d+)?\s?%")
#: words that turn two figures into a comparison of two versions
_CUE = re.compile(r"->|→|\bagainst\b|\binstead of\b|\bwithout\b|\bfrom\b.+\bto\b|\bbefore\b|"
                  r"\bafter\b|\bcompared\b|\bversus\b|\bvs\b|\bimprov|\brose\b|\bfell\b|"
                  r"\bfalls?\b|\bgain(?:ed|s)?\b|\blost\b|\bloses\b|\bdrop(?:s|ped)?\b", re.I)
#: "0.73 -> 0.86", "0.92 instead of 0.96", "with / without": a change of a measured figure
_PAIR = re.compile(r"\d\.\d+\s*(?:->|→)\s*\d|\d\.\d+\s+(?:instead of|against|versus|vs\.?)\s+\d"
                   r"|\bwith\s*/\s*without\b|\bwithout\s*/\s*with\b", re.I)


def history_figures(text: str) -> list[str]:
    """The sentences of ``text`` that compare measured figures: an arrow, "instead of" or
    "against" between two decimals, a "with / without" pair, or two percentages in a sentence
    with a comparison cue (``_CUE``).  A default ("default 0.9"), a range ("in (0, 1]") or a
    single measured level ("a 60%-occluded view") is not flagged."""
    flat = " ".join(text.split())
    return [s for s in re.split(r"\.\s+", flat)
            if _PAIR.search(s) or (len(_PCT.findall(s)) >= 2 and _CUE.search(s))]


@pytest.mark.parametrize("text", [
    "revisit pairs in one aspect 0.73 -> 0.86, hierarchy aspect accuracy 0.893 -> 0.923.",
    "no gate lost the occluded queries (63% correct against 83% gated).",
    "moved office at 30 / 60% from 96.2 / 89.6 to 94.8 / 92.4%.",
    "pairs sharing an aspect were 83 / 93 / 86% without it, 89 / 100 / 100% with 6.",
    "Right-place rate with / without: office 82.1 / 76.2%.",
    "a search over all rotations matched more: precision 0.92 instead of 0.96.",
])
def test_history_figures_are_recognized(text):
    assert history_figures(text)


@pytest.mark.parametrize("text", [
    "fraction of the variance kept (default 0.99).",
    "the outlier probability (default 0.2; 0: off), in [0, 1).",
    "a 60%-occluded view can carry the largest evidence the floor allows.",
    "at 0 / 30 / 45 / 60% occlusion the filter tracks the aspect.",
    "raising the dimension p -> p + 1 is accepted when the savings grow.",
    "covers 30% of the panorama with random rectangles (default 0.3).",
])
def test_defaults_and_levels_are_not_history(text):
    assert not history_figures(text)


def _docstrings(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "name", "<module>"), node.body[0].lineno, doc


def test_no_docstring_quotes_before_after_figures():
    found = [f"{path.relative_to(SRC.parent)}:{line} {name}: {s[:160]}"
             for path in sorted(SRC.rglob("*.py")) for name, line, doc in _docstrings(path)
             for s in history_figures(doc)]
    assert not found, ("docstrings quoting measured before/after figures (move them to "
                       "evaluation/ablations/<option>/README.md or CHANGELOG.md):\n"
                       + "\n".join(found))


# ---------------------------------------------------------------------------- stored params

#: the flat records of AspectParams, ForceParams and OnlineParams' own fields as model files
#: written before the split store them (the defaults)
OLD_ASPECTS = {
    "space": "gram", "energy": 0.99, "noise": "bounded", "noise_sigma": None,
    "rotation_deg": 1.875, "sequence_fraction": 0.2, "theta1": 5.0, "theta2": 2.5,
    "seed_size": 3, "seed_dim": 0, "seed_stride": 2, "knn": 12, "max_dim": 2,
    "growth_fraction": 0.5, "raise_margin": 0.0, "assign_knn": 12, "assign_rounds": 30,
    "assign_truncate": "auto", "k1": 1.0, "k2": 0.1, "k3": 1.0, "tabu_iters": 200,
    "tabu_patience": 40, "tabu_tenure": 7}
OLD_FORCE = {
    "kappa": 1.0, "gamma": 0.5, "rot_weight": 20.0, "rep_weight": 1.0, "force_law": "unit",
    "rep_cutoff": None, "shield": True, "gravity": 0.05, "t0": 0.5, "cooling": 0.97,
    "t_min": 0.05, "step": 0.5, "momentum": 0.8, "max_iter": 10000, "tol": 1e-3,
    "patience": 10, "time_limit": None, "jitter": 0.01, "merge_ratio": 0.5,
    "merge_ref": "median", "merge_rounds": 5, "block": 1024, "pieces": "separate"}
OLD_ONLINE = {
    "global_dim": 60, "compass_dim": 12, "compass_refresh": 10, "stored_global_dim": 6,
    "guard_dim": 1, "screen_k": 8, "n_candidates": 3, "robust": True, "revisit_gap": 60,
    "revisit_radius": 0.35, "revisit_lag": 3, "revisit_factor": 1.25,
    "revisit_factor_max": 2.5, "revisit_window": 10, "revisit_priority": True,
    "revisit_shift_window": 8, "revisit_heading_sigma_deg": 1.0, "revisit_theta_scale": 2.0,
    "noise_window": 200, "merge_every": 25, "relayout_every": 0, "calibration_every": 2,
    "calibration_aspects": 8, "max_gap": 3, "store_dtype": "float16"}


def _current():
    from hierloc.build import BuildParams
    from hierloc.online import OnlineParams

    return BuildParams().to_dict(), OnlineParams().to_dict()


def test_an_old_flat_record_reads_as_the_current_defaults():
    build, online = _current()
    old_build = {**build, "aspects": OLD_ASPECTS, "force": OLD_FORCE}
    assert upgrade_params(old_build) == build
    own = {k: v for k, v in online.items() if k not in ("global_space", "revisit")}
    old_online = {"online": {**own, **OLD_ONLINE, "aspects": OLD_ASPECTS, "force": OLD_FORCE}}
    assert upgrade_params(old_online) == {"online": online}
    # a current record is left as it is, and so is anything that is not a record
    assert upgrade_params(build) == build and upgrade_params({"online": online}) == \
        {"online": online}
    assert upgrade_params(None) is None and upgrade_params({}) == {}


def test_a_removed_option_off_its_kept_behaviour_stays_on_record():
    old = {"online": {**OLD_ONLINE, "robust": False}}
    got = upgrade_params(old)["online"]
    assert got["robust"] is False and "revisit_priority" not in got
    assert got["revisit"]["gap"] == 60 and got["global_space"]["stored_dim"] == 6


def test_the_tables_name_current_fields_only():
    from hierloc.aspects import AspectParams
    from hierloc.online import OnlineParams
    from hierloc.topology import ForceParams

    classes = {"aspects": AspectParams, "force": ForceParams, "online": OnlineParams}
    for group, table in MOVED.items():
        cls = classes[group]
        top = {f.name for f in dataclasses.fields(cls)}
        for old, new in table.items():
            cur = cls()
            for part in new.split("."):
                assert part in {f.name for f in dataclasses.fields(cur)}, (group, old, new)
                cur = getattr(cur, part)
            assert old not in top or dataclasses.is_dataclass(getattr(cls(), old)), (group, old)
    for group, table in REMOVED.items():
        top = {f.name for f in dataclasses.fields(classes[group])}
        assert not set(table) & top, group


def test_the_shipped_model_reads_in_the_current_layout():
    from hierloc.build import BuildParams
    from hierloc.hmap import HierarchicalMap

    shipped = HierarchicalMap.load(SRC.parent / "models" / "office.hmap")
    assert shipped.params == BuildParams().to_dict()


# ---------------------------------------------------------------------------- ablations

def _ablation_common():
    spec = importlib.util.spec_from_file_location("ablation_common", ABLATIONS / "common.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("run_py", sorted(ABLATIONS.glob("*/run.py")),
                         ids=lambda p: p.parent.name)
def test_every_ablation_option_names_a_current_field(run_py):
    from hierloc.build import BuildParams
    from hierloc.localize import LocalizeParams

    common = _ablation_common()
    options = re.findall(r"run_ablation\(\s*\"([^\"]+)\"", run_py.read_text())
    assert options, f"{run_py}: no run_ablation(\"option\", ...) call"
    for option in options:
        if option.startswith("build."):
            common.get_path(BuildParams(), option.removeprefix("build."))
        else:
            common.get_path(LocalizeParams(), option)
