"""Regenerate every evaluation figure of the seeds on the simulated worlds, into one folder.

Štivec et al. (Stivec, Jogan & Leonardis): Fig. 9 (hierarchical vs flat layout on a time axis),
Fig. 15 (probability of the correct aspect vs occlusion), Fig. 16 (localization error vs
occlusion), Fig. 17 (distance profiles at each occlusion level); Jogan et al. (Jogan et al.):
Fig. 5 (point-to-point navigation, clean / occluded and re-lit with the robust features off
and on).  Plus the kidnapped-robot belief figure of the Bayesian layer.

For each world (default office, outdoor, campus): simulate (seed), build the map, then
``OUT/<world>/occlusion``, ``kidnapped``, ``layout`` and ``homing`` exactly as the
``hierloc evaluate`` commands write them, and ``OUT/README.md`` naming every figure, the seed
figure it reproduces and its headline numbers.  Worlds are simulated and built in parallel on
the executor; every evaluation runs its tasks on the same executor.

    python evaluation/paper_figures.py -o paper-figures                 # full (tens of minutes)
    python evaluation/paper_figures.py -o paper-figures --quick         # ~10 minutes, 2 cores
    python evaluation/paper_figures.py -o pf --worlds office --dask local
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hierloc._util import HierlocError, atomic_dir
from hierloc.evaluate.executor import make_executor
from hierloc.evaluate.homing import HomingParams, run_homing, write_homing_figures
from hierloc.evaluate.kidnapped import KidnapParams, run_kidnapped, write_kidnap_figures
from hierloc.evaluate.layout import LayoutParams, run_layout, write_layout_figure
from hierloc.evaluate.report import (
    homing_sections,
    kidnap_sections,
    layout_sections,
    sweep_sections,
    write_html,
    write_json,
    write_markdown,
)
from hierloc.evaluate.sweep import SweepParams, run_sweep, write_sweep_figures

FIGURES = [
    ("occlusion/fig15_correct_aspect.png", "Štivec et al. Fig. 15",
     "probability of the correct visual aspect against occlusion, four methods"),
    ("occlusion/fig16_position_error.png", "Štivec et al. Fig. 16",
     "localization error (m) against occlusion, four methods (filter added)"),
    ("occlusion/fig17_distance_profiles.png", "Štivec et al. Fig. 17",
     "distances from a test projection to all training projections at each level"),
    ("layout/fig9_layout_timing.png", "Štivec et al. Fig. 9",
     "stages of map building on a time axis, hierarchical against flat (capped)"),
    ("homing/fig5_homing_pair0.png", "Jogan et al. Fig. 5",
     "closed-loop homing: clean / occluded + re-lit, robust features off and on"),
    ("kidnapped/kidnapped_belief_filter.png", "(beyond the seeds)",
     "belief in the true aspect around each teleport, kidnap flags"),
]


def _prepare(task):
    """Simulate one world and build its map (a picklable task for the executor)."""
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.sim import simulate

    world, seed, root = task
    root = Path(root)
    ds_dir = simulate(world, seed=seed).write(root / world / "dataset")
    hmap = build_map(read_dataset(ds_dir, split="train"), seed=seed, progress=False)
    hmap.info["split"] = "train"
    model = hmap.save(root / world / f"{world}.hmap")
    return world, str(ds_dir), str(model)


def _write(folder: Path, title: str, rep: dict, figures, sections) -> None:
    figures(rep, folder)
    write_json(folder / "report.json", rep)
    secs = sections(rep)
    write_markdown(folder / "report.md", title, secs)
    write_html(folder / "report.html", title, secs)


def run(out, worlds, seed=0, quick=False, workers=2, dask=None, say=print):
    stride = 6 if quick else 1
    trials = 1 if quick else 3
    limit = 30.0 if quick else 120.0
    rows = []
    with atomic_dir(out) as tmp, make_executor(workers, dask) as ex:
        t0 = time.perf_counter()
        say(f"simulating and building {', '.join(worlds)} on {ex.describe()} ...")
        prepared = ex.map(_prepare, [(w, seed, str(tmp)) for w in worlds])
        say(f"  maps ready ({time.perf_counter() - t0:.0f} s)")
        for world, ds_dir, model in prepared:
            base = tmp / world
            say(f"[{world}] occlusion sweep ...")
            sw = run_sweep(model, ds_dir, SweepParams(seed=seed, stride=stride, trials=trials),
                           executor=ex)
            (base / "occlusion").mkdir()
            _write(base / "occlusion", f"Occlusion sweep: {world}", sw, write_sweep_figures,
                   sweep_sections)
            say(f"[{world}] kidnapped robot ...")
            kp = KidnapParams(seed=seed, trials=trials, stride=2 if quick else 1)
            kd = run_kidnapped(model, ds_dir, kp, executor=ex)
            (base / "kidnapped").mkdir()
            _write(base / "kidnapped", f"Kidnapped robot: {world}", kd, write_kidnap_figures,
                   kidnap_sections)
            say(f"[{world}] layout timing ...")
            ly = run_layout(ds_dir, LayoutParams(time_limit=limit, seed=seed), executor=ex)
            (base / "layout").mkdir()
            _write(base / "layout", f"Layout timing: {world}", ly, write_layout_figure,
                   layout_sections)
            say(f"[{world}] homing ...")
            from hierloc.hmap import HierarchicalMap

            hm = run_homing(world, HomingParams(seed=seed, pairs=2 if quick else 3),
                            executor=ex, hmap=HierarchicalMap.load(model))
            (base / "homing").mkdir()
            _write(base / "homing", f"Homing: {world}", hm, write_homing_figures,
                   homing_sections)
            rows.append((world, sw, kd, ly, hm))
        _readme(tmp / "README.md", rows, seed, quick)
    say(f"wrote {out}/README.md")


def _readme(path: Path, rows, seed, quick):
    lines = ["# Figures of the seeds, regenerated on the simulated worlds", "",
             f"Made by `python evaluation/paper_figures.py` (seed {seed}"
             f"{', --quick' if quick else ''}). Each world's folder holds the dataset, the map "
             "and one folder per evaluation with report.json (every plotted number), "
             "report.md and report.html.", "",
             "| file (per world) | reproduces | what it shows |", "| --- | --- | --- |"]
    lines += [f"| `{f}` | {ref} | {what} |" for f, ref, what in FIGURES]
    lines += [""]
    for world, sw, kd, ly, hm in rows:
        M = sw["methods"]
        hi = len(sw["levels"]) - 1
        lines += [f"## {world}", "",
                  f"- Fig. 15 at {100 * sw['levels'][hi]:.0f}% occlusion: " + ", ".join(
                      f"{m} {sw['curves']['correct_aspect'][m][hi]:.2f}" for m in M),
                  "- Fig. 16 mean error (m) per level: " + "; ".join(
                      f"{m} " + "/".join(f"{v:.2f}" for v in sw["curves"]["position_error_m"][m])
                      for m in M)]
        for m, s in kd["summary"].items():
            lines.append(f"- kidnapped ({m}): success {s['success_rate']:.2f}, teleports kept "
                         f"{s['teleport_success_rate']:.2f}, {s['false_alarms']} false alarms")
        s = ly["summary"]
        lines.append(f"- Fig. 9: hierarchical layout {s['hierarchical_layout_seconds']:.1f} s, "
                     f"flat {'>= ' if s['flat_capped'] else ''}{s['flat_layout_seconds']:.1f} s")
        lines.append("- Fig. 5 median final distance (m): " + ", ".join(
            f"{k} {v['median_final_distance']:.2f}" for k, v in hm["summary"].items()))
        lines.append("")
    path.write_text("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--worlds", default="office,outdoor,campus")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="fewer frames and trials")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--dask", default=None, help="scheduler address or 'local'")
    args = ap.parse_args(argv)
    from hierloc.sim import world_names

    worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
    try:
        for w in worlds:
            if w not in world_names():
                raise HierlocError(f"unknown world {w!r}; known worlds: "
                                   f"{', '.join(world_names())}")
        if not worlds:
            raise HierlocError("--worlds: empty list")
        run(args.output, worlds, args.seed, args.quick, args.workers, args.dask)
    except HierlocError as exc:
        print(f"paper_figures: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
