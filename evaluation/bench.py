"""hierloc benchmarks, measured side by side in one run (Štivec et al. / Jogan et al. figures of
merit).

Sections (each also runnable alone from its own script in this folder):

- ``compass``: all-rotation scoring by FFT vs rotate-and-project on identical inputs
  (speed ratio, and proof that both choose the same rotation) — Štivec et al. Appendix A;
- ``subspace``: incremental eigenspace update per image vs scikit-learn's IncrementalPCA
  on the same stream, robust coefficients per query — Jogan et al. Sec. 3.2, 3.3;
- ``layout``: hierarchical vs flat force layout to a stable solution — Štivec et al. Fig. 9;
- ``build``: map build time per frame at 300 and 1,200 frames and the cost exponent;
- ``localize``: frames per second of each localization method (when built);
- ``sim``: simulator panoramas per second;
- ``online``: per-frame cost of online mapping (median ms at 48x192) and its slope in the
  number of frames seen — Jogan et al. Sec. 3.3.

    .venv/bin/python evaluation/bench.py [--quick] [--json] [--only compass,subspace,...]

``--quick`` finishes in under a minute; ``--json`` prints one JSON object.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent

SECTIONS = ("compass", "subspace", "layout", "build", "localize", "sim", "online")
QUICK_SKIP = ("build",)      # minutes even at its smallest size


def _load(name: str):
    """Load the sibling script ``bench_<name>.py`` as a module (no sys.path changes)."""
    path = HERE / f"bench_{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _section(name: str, quick: bool) -> dict:
    mod = _load(name)
    t0 = time.perf_counter()
    res = mod.run(quick=quick)
    res["_seconds"] = round(time.perf_counter() - t0, 2)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small runs, under a minute")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--only", default=None, help="comma-separated sections")
    a = ap.parse_args(argv)
    names = SECTIONS if a.only is None else tuple(s.strip() for s in a.only.split(","))
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"bench: unknown sections {unknown}; known: {', '.join(SECTIONS)}",
              file=sys.stderr)
        return 2
    out = {"quick": a.quick}
    for name in names:
        if a.quick and a.only is None and name in QUICK_SKIP:
            out[name] = {"skipped": "too slow for --quick; run with --only " + name}
            continue
        if not (HERE / f"bench_{name}.py").exists():
            out[name] = {"skipped": "not built yet"}
            continue
        try:
            out[name] = _section(name, a.quick)
        except Exception as exc:  # a failing section is reported, the others still run
            out[name] = {"error": f"{type(exc).__name__}: {exc}",
                         "traceback": traceback.format_exc(limit=3)}
        if not a.json:
            print(f"== {name}\n{json.dumps(out[name], indent=1, default=str)}", flush=True)
    if a.json:
        print(json.dumps(out, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
