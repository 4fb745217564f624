"""``hierloc demo``: the whole pipeline on the simulated office, in a few minutes.

Simulates the ``office`` world (Štivec et al. Sec. 3.1: three loops around a table), builds the
hierarchical map (Sec. 2), draws it (Fig. 3a, 3b/14a, 7/14b), runs the occlusion sweep of
Sec. 3.2 (Fig. 15, 16, 17; every ``sweep_stride``-th test frame so that it fits the time
budget) and the kidnapped-robot protocol, and writes ``report.md``, ``report.html`` (figures
embedded) and ``report.json`` into one folder, atomically (a temporary folder renamed at the
end).  Budget on a 2-core machine: simulate ~5 s, build ~60 s, the evaluations the rest of
5 minutes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from hierloc._util import HierlocError, atomic_dir
from hierloc.evaluate.common import jsonable
from hierloc.evaluate.executor import make_executor
from hierloc.evaluate.kidnapped import KidnapParams, run_kidnapped, write_kidnap_figures
from hierloc.evaluate.report import (
    Section,
    kidnap_sections,
    sweep_sections,
    write_html,
    write_json,
    write_markdown,
)
from hierloc.evaluate.sweep import SweepParams, run_sweep, write_sweep_figures

__all__ = ["DemoParams", "run_demo"]


@dataclass(frozen=True)
class DemoParams:
    """What the demo runs (defaults sized for <= 5 minutes on 2 cores).

    world : simulated world (default ``office``).  seed : simulation, build and evaluation seed.
    workers : local processes for the map's bottom-level layouts and the evaluations (2).
    sweep_stride : every k-th test frame in the occlusion sweep (4 -> 72 of 288 frames).
    kidnap_stride, kidnap_trials, kidnap_teleports : the kidnapped-robot protocol (2, 3, 3).
    """

    world: str = "office"
    seed: int = 0
    workers: int = 2
    sweep_stride: int = 4
    kidnap_stride: int = 2
    kidnap_trials: int = 3
    kidnap_teleports: int = 3


def run_demo(out_dir, params: DemoParams | None = None, echo=print) -> Path:
    """Run the demo into ``out_dir`` (replaced atomically); returns the report.md path."""
    from hierloc.build import build_map
    from hierloc.data import read_dataset
    from hierloc.plots import plot_map
    from hierloc.sim import simulate, world_names

    params = DemoParams() if params is None else params
    if params.world not in world_names():
        raise HierlocError(f"unknown world {params.world!r}; known worlds: "
                           f"{', '.join(world_names())}")
    out = Path(out_dir)
    t_start = time.perf_counter()
    timings = {}
    with atomic_dir(out, "demo") as tmp:
        t0 = time.perf_counter()
        echo(f"[demo] simulating the {params.world} world (seed {params.seed}) ...")
        run = simulate(params.world, seed=params.seed)
        ds_dir = run.write(tmp / params.world)
        timings["simulate"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        train = read_dataset(ds_dir, split="train")
        echo(f"[demo] building the map of {len(train)} training frames ...")
        hmap = build_map(train, seed=params.seed, workers=params.workers, progress=False)
        hmap.info["split"] = "train"
        model = hmap.save(tmp / f"{params.world}.hmap")
        plot_map(hmap, tmp, truth_xy=None if hmap.truth is None else hmap.truth[:, :2])
        timings["build"] = time.perf_counter() - t0
        echo(f"[demo] map: {hmap.n_aspects} aspects, {len(hmap.top_edges)} top-level edges "
             f"({timings['build']:.0f} s)")

        with make_executor(params.workers) as ex:
            t0 = time.perf_counter()
            sweep = run_sweep(model, ds_dir, SweepParams(seed=params.seed,
                                                         stride=params.sweep_stride),
                              executor=ex, progress=lambda s: echo("[demo] " + s))
            write_sweep_figures(sweep, tmp)
            timings["occlusion sweep"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            kid = run_kidnapped(model, ds_dir, KidnapParams(
                seed=params.seed, trials=params.kidnap_trials, teleports=params.kidnap_teleports,
                stride=params.kidnap_stride), executor=ex,
                progress=lambda s: echo("[demo] " + s))
            write_kidnap_figures(kid, tmp)
            timings["kidnapped"] = time.perf_counter() - t0
        timings["total"] = time.perf_counter() - t_start
        for rep in (sweep, kid):          # name the final locations, not the temporary ones
            rep["model"] = str(out / model.name)
            rep["dataset"] = str(out / ds_dir.name)
        doc = jsonable({"kind": "demo", "world": params.world, "seed": params.seed,
                        "map": {"n_training_frames": int(hmap.frames.size),
                                "n_aspects": int(hmap.n_aspects),
                                "n_top_edges": int(len(hmap.top_edges)),
                                "merged_pairs": int(len(hmap.merged_frames())),
                                "build_timings": hmap.timings},
                        "timings": timings, "occlusion": sweep, "kidnapped": kid})
        write_json(tmp / "report.json", doc)
        map_sec = Section(
            "The map (Štivec et al. Fig. 3, 7, 14)",
            [f"Simulated `{params.world}` (seed {params.seed}): {int(hmap.frames.size)} "
             f"training and {int((run.split == 'test').sum())} test frames. The map: "
             f"{hmap.n_aspects} visual aspects, {len(hmap.top_edges)} top-level edges, "
             f"{len(hmap.merged_frames())} merged (loop-closing) node pairs."], None,
            [("hierarchy.png", "Hierarchy of topological maps, Level 1 and Level 0 layouts "
                              "(after Štivec et al., Fig. 7)"),
             ("membership.png", "Aspect membership along the training sequence "
                              "(after Štivec et al., Fig. 3a)"),
             ("aspects_on_path.png",
              "Visual aspects on the true path (after Štivec et al., Fig. 3b)")])
        time_sec = Section("Run time", [", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
                                        + f" ({params.workers} worker processes)."])
        intro = [f"Everything here was produced by `hierloc demo` into `{out}`; the numbers are "
                 "in report.json (every plotted value), the model and the dataset are in this "
                 "folder, so `hierloc evaluate occlusion` and `kidnapped` can be re-run on "
                 "them with more frames."]
        secs = [map_sec] + sweep_sections(sweep) + kidnap_sections(kid) + [time_sec]
        title = f"hierloc demo: {params.world}"
        write_markdown(tmp / "report.md", title, secs, intro)
        write_html(tmp / "report.html", title, secs, intro)
    echo(f"[demo] done in {timings['total']:.0f} s")
    return out / "report.md"
