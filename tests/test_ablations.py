"""The ablation folders of evaluation/ablations and their common runner.

Every folder holds a README.md with the sections Question, Command, Table and "On the tune
worlds", and a run.py whose --help exits 0; the runner's dotted options, report-world refusal
and paired differences are checked on hand-made values, and so are the options report's
allowance of the report worlds, its list of the adopted options and its summary.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hierloc._util import HierlocError
from hierloc.bayes import HeadingParams
from hierloc.localize import LocalizeParams

ROOT = Path(__file__).resolve().parents[1] / "evaluation" / "ablations"
FOLDERS = sorted(p for p in ROOT.iterdir() if p.is_dir() and not p.name.startswith("__")
                 and p.name != "removed")
#: options measured and then removed (one code path left): their record, no run.py
REMOVED = sorted(p for p in (ROOT / "removed").iterdir() if p.is_dir())


def _common():
    spec = importlib.util.spec_from_file_location("ablation_common", ROOT / "common.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


common = _common()


def test_the_required_folders_exist():
    names = {p.name for p in FOLDERS}
    required = {"error_repeats", "clean_plain", "track_coefficients", "heading_vote",
                "heading_filter", "kidnap_confirm", "global_templates", "occluded_outlier",
                "particle_hop", "off_path", "direction_floor",
                "overlap_reach", "clean_full_error", "plain_match", "assign_knn"}
    assert required <= names
    assert {"filter_error", "kidnap_test", "rotation_evidence", "temper"} <= \
        {p.name for p in REMOVED}


@pytest.mark.parametrize("folder", REMOVED, ids=lambda p: p.name)
def test_removed_options_keep_their_record_and_are_gone_from_the_parameters(folder):
    text = (folder / "README.md").read_text()
    assert "## Question" in text and "## Table" in text
    assert not (folder / "run.py").exists()
    with pytest.raises(HierlocError, match="no field"):
        common.get_path(LocalizeParams(), folder.name)


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_folder_has_readme_sections_and_run_py(folder):
    text = (folder / "README.md").read_text()
    heads = [line.strip() for line in text.splitlines() if line.startswith("## ")]
    for want in ("## Question", "## Command", "## Table", "## On the tune worlds"):
        assert want in heads, f"{folder.name}: no section {want!r}"
    assert f"python evaluation/ablations/{folder.name}/run.py" in text
    assert (folder / "run.py").is_file()
    # every folder's run.py calls the common runner
    assert "run_ablation(" in (folder / "run.py").read_text()


def test_every_run_py_helps():
    # all at once (one process each), so the test stays fast on two cores
    procs = {p.name: subprocess.Popen([sys.executable, str(p / "run.py"), "--help"],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for p in FOLDERS}
    for name, proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, f"{name}: {err}"
        assert "--worlds" in out and "--seeds" in out and "--json" in out


def test_dotted_options_replace_nested_fields():
    p = LocalizeParams()
    q = common.replace_path(p, "filter.kidnap.level", 0.3)
    assert q.filter.kidnap.level == 0.3 and q.filter.kidnap.window == p.filter.kidnap.window
    assert p.filter.kidnap.level == 0.5                    # the original is untouched
    assert common.get_path(q, "filter.kidnap.level") == 0.3
    r = common.replace_path(p, "filter.heading.kalman", None)
    assert r.filter.heading.kalman is None and p.filter.heading.kalman == HeadingParams()
    assert common.replace_path(p, "projection.final_refits", 2).projection.final_refits == 2
    with pytest.raises(HierlocError, match="no field 'nope'"):
        common.get_path(p, "filter.motion.nope")
    with pytest.raises(HierlocError, match="not a parameter set"):
        common.get_path(r, "filter.heading.kalman.gate")
    with pytest.raises(HierlocError, match="FilterParams"):       # validation still runs
        common.replace_path(p, "filter.error_repeats", 0)


def test_report_worlds_are_refused():
    for ok in ("office", "indoor-0", "mixed-9", "outdoor-110", "mixed--2"):
        assert common.check_world(ok) == ok
    for bad in ("indoor-100", "outdoor-105", "mixed-109"):
        with pytest.raises(HierlocError, match="report world"):
            common.check_world(bad)


def test_paired_differences_and_table():
    # two values on three seeds; the paired difference is the mean of per-seed differences
    base = [0.90, 0.95, 0.80]
    other = [0.92, 0.94, 0.86]
    runs = []
    for vi, (label, rates) in enumerate((("3 (default)", base), ("1", other))):
        for sd, r in enumerate(rates):
            runs.append({"world": "office", "method": "filter", "level": 0.6, "value": label,
                         "vi": vi, "seed": sd, "correct_aspect_rate": r, "correct_rate": r,
                         "median_position_error": 0.1 + sd, "n_kidnap_flags": sd})
    variants = [(3, None, None), (1, None, None)]
    rows = common._rows(runs, variants, 3, 0)
    by = {r["value"]: r for r in rows}
    d = np.subtract(other, base)
    assert by["1"]["diff"] == pytest.approx(d.mean())
    assert by["1"]["diff_sem"] == pytest.approx(d.std(ddof=1) / np.sqrt(3))
    assert by["1"]["rate"] == pytest.approx(np.mean(other))
    assert by["3 (default)"]["default"] and by["3 (default)"]["kidnap_flags"] == 3
    assert by["1"]["median_position_error"] == pytest.approx(1.1)
    table = common.format_table("error_repeats", rows)
    assert f"+{100 * d.mean():.2f} ± {100 * d.std(ddof=1) / np.sqrt(3):.2f}" in table
    assert table.count("| office | filter | 60% |") == 2


def test_bad_grid_is_refused_before_any_work(tmp_path):
    with pytest.raises(HierlocError, match="--levels"):
        common.run_ablation("filter.error_repeats", (1, 3), levels=(1.5,), cache=tmp_path)
    with pytest.raises(HierlocError, match="--methods"):
        common.run_ablation("filter.error_repeats", (1, 3), methods=("nope",), cache=tmp_path)
    with pytest.raises(HierlocError, match="report world"):
        common.run_ablation("filter.error_repeats", (1, 3), worlds=("indoor-101",), cache=tmp_path)
    with pytest.raises(HierlocError, match="FilterParams"):
        common.run_ablation("filter.error_repeats", (0, 3), cache=tmp_path)
    assert not any(tmp_path.iterdir())


def test_report_worlds_are_allowed_only_for_the_effect_report(tmp_path):
    assert common.is_report_world("mixed-109") and not common.is_report_world("mixed-9")
    assert common.check_world("indoor-100", report=True) == "indoor-100"
    with pytest.raises(HierlocError, match="report world"):
        common.check_world("indoor-100", report=False)
    # with report=True the world passes and the next check (no seeds) stops the run
    with pytest.raises(HierlocError, match="--seeds"):
        common.run_ablation("filter.error_repeats", (1,), worlds=("indoor-101",), seeds=(),
                            cache=tmp_path, report=True)
    with pytest.raises(HierlocError, match="report world"):
        common.run_ablation("filter.error_repeats", (1,), worlds=("indoor-101",), seeds=(),
                            cache=tmp_path)
    assert not any(tmp_path.iterdir())
    assert "not used to choose defaults" in common.REPORT_LABEL


def _options_report():
    path = ROOT.parent / "options_report.py"
    spec = importlib.util.spec_from_file_location("options_report", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("options_report", mod)       # its dataclass looks its module up
    spec.loader.exec_module(sys.modules["options_report"])
    return sys.modules["options_report"]


def test_the_options_report_covers_every_adopted_option_with_its_run_py_value():
    import ast

    from hierloc.build import BuildParams

    rep = _options_report()
    readme = (ROOT.parent / "README.md").read_text()
    adopted = readme.split("Adopted (")[1].split("Measured and not adopted")[0]
    folders = {line.split("`")[1] for line in adopted.splitlines()
               if line.startswith("| [`") and "(removed)" not in line}
    assert folders == {o.folder for o in rep.OPTIONS}
    for o in rep.OPTIONS:
        tree = ast.parse((ROOT / o.folder / "run.py").read_text())
        calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                 and getattr(n.func, "id", None) == "run_ablation"
                 and isinstance(n.args[0], ast.Constant) and n.args[0].value == o.option]
        assert calls, f"{o.folder}/run.py does not measure {o.option}"
        listed = [ast.unparse(v) for v in calls[0].args[1].elts]
        assert repr(o.alternative) in listed, (o.option, listed)
        base = BuildParams() if o.option.startswith("build.") else LocalizeParams()
        default = common.get_path(base, o.option.removeprefix("build."))
        assert not common._same(default, o.alternative), o.option


def test_the_options_report_summary_signs_worst_world_and_against():
    rep = _options_report()

    def res(d_rate, a_rate):
        row = {"method": "filter", "level": 0.6, "kidnap_flags": 0, "diff_sem": float("nan")}
        return {"default": "3 (default)", "seconds": 1.0, "maps": [],
                "rows": [{**row, "default": True, "rate": d_rate},
                         {**row, "default": False, "rate": a_rate}]}

    opt = rep.Option("error_repeats", "filter.error_repeats", 1, ("filter",))
    # the default loses 2, 3 and 4 points: against the default beyond 2 s.e.
    s = rep.summarize(opt, {"a": res(0.90, 0.92), "b": res(0.80, 0.83), "c": res(0.70, 0.74)})
    (c,) = s["cells"]
    e = np.array([-0.02, -0.03, -0.04])
    assert c["effect"] == pytest.approx(e.mean())
    assert c["effect_sem"] == pytest.approx(e.std(ddof=1) / np.sqrt(3))
    assert c["worst_world"] == "c" and c["worst_effect"] == pytest.approx(-0.04)
    assert c["default_rate"] == pytest.approx(0.80) and c["against"] and s["default"] == "3"
    header = {"worlds": ["a", "b", "c"], "levels": [0.6], "seeds": [0], "limit": 150,
              "report": True, "package": "p", "package_commit": "x", "seconds": 60.0,
              "command": "c"}
    text = rep.format_report([s], header)
    assert common.REPORT_LABEL in text and "| **yes** |" in text
    assert "- `filter.error_repeats` (default 3, alternative 1), filter at 60%" in text
    # a default that wins on two worlds and loses on one is not against it
    s = rep.summarize(opt, {"a": res(0.90, 0.85), "b": res(0.80, 0.75), "c": res(0.70, 0.71)})
    assert not s["cells"][0]["against"] and s["cells"][0]["worst_world"] == "c"
