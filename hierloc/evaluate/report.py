"""Reports of the evaluations: report.json (every number plotted), report.md and report.html.

The figures reproduce Štivec et al. Fig. 9, 15, 16, 17 and Jogan et al. Fig. 5; this module only
turns
the report documents of :mod:`.sweep`, :mod:`.kidnapped`, :mod:`.layout` and :mod:`.homing`
into text: a Markdown file with the figures linked, an HTML file with them embedded (base64),
so it can be opened or mailed alone.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

__all__ = ["Section", "write_json", "write_markdown", "write_html", "sweep_sections",
           "kidnap_sections", "layout_sections", "homing_sections", "placerec_sections", "fmt"]


class Section:
    """A heading, paragraphs, an optional table and figures (file names in the folder)."""

    def __init__(self, heading: str, paragraphs=(), table=None, figures=(), level: int = 2):
        self.heading = heading
        self.paragraphs = list(paragraphs)
        self.table = table            # (header list, rows list of lists) or None
        self.figures = list(figures)  # [(file, caption)]
        self.level = level


def fmt(v, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def write_json(path, doc) -> Path:
    path = Path(path)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path


def _md_table(header, rows) -> str:
    out = ["| " + " | ".join(str(h) for h in header) + " |",
           "|" + "|".join(" --- " for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def write_markdown(path, title: str, sections, intro=()) -> Path:
    lines = [f"# {title}", ""]
    for p in intro:
        lines += [p, ""]
    for s in sections:
        lines += ["#" * s.level + " " + s.heading, ""]
        for p in s.paragraphs:
            lines += [p, ""]
        if s.table is not None:
            lines += [_md_table(*s.table), ""]
        for f, cap in s.figures:
            lines += [f"![{cap}]({f})", "", f"*{cap}*", ""]
    path = Path(path)
    path.write_text("\n".join(lines))
    return path


def write_html(path, title: str, sections, intro=(), embed: bool = True) -> Path:
    """The same content as HTML; figures embedded as base64 PNG (``embed``) or linked."""
    path = Path(path)
    e = html.escape
    parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'>", f"<title>{e(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;}"
             "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:2px 8px;"
             "text-align:right}img{max-width:100%}figcaption{font-style:italic;color:#444}"
             "code{background:#f3f3f3}</style></head><body>", f"<h1>{e(title)}</h1>"]
    parts += [f"<p>{_inline(p)}</p>" for p in intro]
    for s in sections:
        parts.append(f"<h{s.level + 0}>{e(s.heading)}</h{s.level + 0}>")
        parts += [f"<p>{_inline(p)}</p>" for p in s.paragraphs]
        if s.table is not None:
            header, rows = s.table
            parts.append("<table><tr>" + "".join(f"<th>{e(str(h))}</th>" for h in header)
                         + "</tr>")
            parts += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>"
                      for r in rows]
            parts.append("</table>")
        for f, cap in s.figures:
            src = f
            fp = path.parent / f
            if embed and fp.is_file():
                src = "data:image/png;base64," + base64.b64encode(fp.read_bytes()).decode()
            parts.append(f"<figure><img src='{src}' alt='{e(cap)}'><figcaption>{e(cap)}"
                         "</figcaption></figure>")
    parts.append("</body></html>")
    path.write_text("\n".join(parts))
    return path


def _inline(text: str) -> str:
    """Escape, then render `code` spans."""
    out, code = [], False
    for piece in html.escape(text).split("`"):
        out.append(f"<code>{piece}</code>" if code else piece)
        code = not code
    return "".join(out)


# ---------------------------------------------------------------------------- sections


def sweep_sections(rep: dict) -> list[Section]:
    L, M = rep["levels"], rep["methods"]
    head = ["occlusion"] + M
    rows_a = [[f"{100 * lv:.0f}%"] + [fmt(rep["curves"]["correct_aspect"][m][i], 2) for m in M]
              for i, lv in enumerate(L)]
    rows_e = [[f"{100 * lv:.0f}%"] + [fmt(rep["curves"]["position_error_m"][m][i], 2)
                                      for m in M] for i, lv in enumerate(L)]
    p = rep["params"]
    info = (f"{rep['n_frames']} frames of the `{p['split']}` split, {p['trials']} trial(s) per "
            f"level, seed {p['seed']}, occlusion fill `{p['fill']}` (random rectangles), map of "
            f"{rep['n_training_frames']} training frames in {rep['n_aspects']} aspects.")
    return [
        Section("Occlusion sweep: correct visual aspect (Štivec et al. Fig. 15)", [info],
                (head, rows_a), [("fig15_correct_aspect.png",
                                  "Probability of the correct aspect against occlusion "
                                  "(after Štivec et al., Fig. 15)")]),
        Section("Occlusion sweep: localization error (Štivec et al. Fig. 16)",
                ["Mean true distance (m) from the test frame to the matched training frame."],
                (head, rows_e), [("fig16_position_error.png",
                                  "Localization error (m) against occlusion "
                                  "(after Štivec et al., Fig. 16)")]),
        Section("Distance profiles (Štivec et al. Fig. 17)",
                [f"Test frame {rep['profiles']['frame']}: distances from its projection to "
                 "every training projection in the global eigenspace (plain, robust) and in the "
                 "eigenspace of its true aspect (robust)."], None,
                [("fig17_distance_profiles.png", "Distance profiles at each occlusion level "
                 "(after Štivec et al., Fig. 17)")]),
    ] + placerec_sections(rep)


def placerec_sections(rep: dict) -> list[Section]:
    """The place-recognition table and figure of a sweep report (none in a report without
    them)."""
    pr = rep.get("place_recognition")
    if not pr:
        return []
    ns = pr["ns"]
    head = ["occlusion", "method"] + [f"recall@{n}" for n in ns] + [
        "AP", "recall at 100% precision"]
    rows = []
    for i, lv in enumerate(rep["levels"]):
        for m in rep["methods"]:
            rows.append([f"{100 * lv:.0f}%", m] + [fmt(pr[f"recall@{n}"][m][i], 2) for n in ns]
                        + [fmt(pr["average_precision"][m][i], 2),
                           fmt(pr["recall_at_100_precision"][m][i], 2)])
    d = pr["threshold_m"]
    without = ", ".join(f"{100 * lv:.0f}%: {k} of {q}" for lv, k, q in
                        zip(rep["levels"], pr["n_without_positive"], pr["n_queries"],
                            strict=True))
    txt = [f"recall@N: share of the frames with a training frame within {d:g} m whose N "
           f"best-ranked training frames include one within {d:g} m of the true position; "
           f"ranked: {pr['ranking']}. Frames without any training frame within {d:g} m are "
           f"left out of the recall (per level: {without}).",
           f"Precision-recall over {pr['score']}, an answer correct when its matched frame "
           f"lies within {d:g} m; AP = {pr['average_precision_definition']}; recall at 100% "
           "precision: the share of the correct answers accepted before the first wrong one. "
           "All trials of a level are pooled."]
    return [Section("Place recognition: recall@N, precision-recall", txt, (head, rows),
                    [("pr_curves.png", "Precision-recall of every method at each occlusion "
                                       "level of the sweep of Štivec et al., Sect. 3.2")])]


def kidnap_sections(rep: dict) -> list[Section]:
    head = ["method", "trials", "success rate", "teleports re-localized and kept",
            "frames to re-localize (median)", "metres (median)", "false alarms",
            "false alarms / 100 frames"]
    rows = []
    for m, s in rep["summary"].items():
        rows.append([m, s["trials"], fmt(s["success_rate"], 2),
                     f"{int(round(s['teleport_success_rate'] * s['teleports']))} of "
                     f"{s['teleports']}",
                     fmt(s["frames_to_relocalize_median"], 1),
                     fmt(s["metres_to_relocalize_median"], 2), s["false_alarms"],
                     fmt(s["false_alarms_per_100_frames"], 2)])
    p = rep["params"]
    txt = (f"{p['trials']} trial(s), {p['teleports']} teleports each over {rep['n_frames']} "
           f"frames (pieces of >= {p['min_piece']} frames shuffled, odometry increment zero "
           f"across a cut). Re-localized: right aspect and matched frame within {p['radius']} m "
           f"for {p['run']} frames in a row; kept: no {p['run']} wrong frames in a row after "
           "that until the next teleport.")
    figs = [(f, f"Belief in the true aspect around each teleport ({f.split('_')[-1][:-4]}; "
             "the kidnapped robot of Štivec et al., Sect. 3.2)")
            for f in rep.get("figures", {})]
    return [Section("Kidnapped robot", [txt], (head, rows), figs)]


def layout_sections(rep: dict) -> list[Section]:
    head = ["layout", "stage", "seconds", "note"]
    rows = [[st["layout"], st["stage"], fmt(st["seconds"], 2), st.get("note", "")]
            for st in rep["stages"]]
    s = rep["summary"]
    how = (f"capped at the time limit of {s['time_limit']:.0f} s, not stable"
           if s["flat_capped"] else s["flat_stopped"])
    txt = (f"{rep['n_frames']} frames, {rep['n_aspects']} aspects. Hierarchical layout "
           f"{s['hierarchical_layout_seconds']:.2f} s; flat layout "
           f"{s['flat_layout_seconds']:.2f} s ({how}); "
           f"ratio flat / hierarchical {'>= ' if s['flat_capped'] else ''}{s['ratio']:.1f}.")
    return [Section("Hierarchical against flat layout (Štivec et al. Fig. 9)", [txt], (head, rows),
                    [("fig9_layout_timing.png", "Stages of map building on a time axis "
                                                  "(after Štivec et al., Fig. 9)")])]


def homing_sections(rep: dict) -> list[Section]:
    head = ["condition", "localization", "start-goal", "steps", "arrived", "final distance (m)"]
    rows = [[r["condition"], r["mode"], f"{r['pair']}", r["steps"], fmt(r["arrived"]),
             fmt(r["final_distance"], 2)] for r in rep["runs"]]
    s = rep["summary"]
    txt = [f"World `{rep['world']}`; the robot moves {rep['params']['step']} m per step toward "
           "the goal panorama, closed loop, up to "
           f"{rep['params']['max_steps']} steps."]
    txt += [f"`{k}`: median final distance {fmt(v['median_final_distance'], 2)} m, within "
            f"{rep['params']['success_radius']} m in {fmt(v['success_rate'], 2)} of the runs"
            for k, v in s.items()]
    if not rep.get("heading_measured", True):
        from hierloc.data.dataset import HEADING_NOT_MEASURED

        txt.append(HEADING_NOT_MEASURED.capitalize() + "; the stops are scored by position.")
    figs = [(f, c) for f, c in rep.get("figure_captions", {}).items()]
    return [Section("Homing: point-to-point navigation (Jogan et al. Fig. 5)", txt, (head, rows),
                    figs)]
