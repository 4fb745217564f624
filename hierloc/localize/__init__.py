"""hierloc.localize: localization in the hierarchical map (Štivec et al. Sect. 3.2; Jogan et al.
Sect. 3.2).

Methods (:class:`Localizer`, ``method=``): ``global`` and ``global-robust`` (one global
eigenspace, plain / robust projection, nearest training projection), ``hierarchy`` (robust
projection into every aspect's eigenspace, least robust error, nearest training projection in
that aspect) and ``filter`` (discrete Bayes filter over aspects + particle filter inside the
aspect + kidnap detection, :mod:`.tracker`).  Queries are first aligned to the map's reference
heading by the visual compass (:mod:`.align`); a query that is one of the map's own training
views is recognized as it by every method (:class:`~hierloc.localize.align.ViewMatcher`,
``LocalizeParams.recognize``).  Parameters are grouped by stage (:mod:`.params`).
:mod:`.evaluate` scores results against ground truth and
re-identifies the training views (:func:`~hierloc.localize.evaluate.reidentify`), :mod:`.io`
writes them.

    from hierloc.localize import Localizer
    loc = Localizer(HierarchicalMap.load("office.hmap"), method="filter", rng=0)
    est = loc.step(image, odometry=(dx, dy, dtheta))
    est.aspect, est.matched_frame, est.heading, est.position, est.kidnapped
"""

from hierloc.localize.align import QueryAligner, ViewMatch, ViewMatcher
from hierloc.localize.estimate import Estimate, Recognized, check_method, odometry_increments
from hierloc.localize.evaluate import (
    aspect_margins,
    heading_errors,
    kidnap_report,
    position_errors,
    reidentify,
    score,
    true_aspects,
    turned_heading,
)
from hierloc.localize.io import format_summary, localize_dataset, write_localize_csv
from hierloc.localize.localizer import Localizer
from hierloc.localize.params import (
    METHODS,
    AlignParams,
    FilterParams,
    HeadingTrackParams,
    HierarchyParams,
    LocalizeParams,
    TeleportParams,
)
from hierloc.subspace.robust_fast import ProjectionParams, robust_project, truncated_errors

__all__ = [
    "METHODS",
    "AlignParams",
    "Estimate",
    "FilterParams",
    "HeadingTrackParams",
    "HierarchyParams",
    "LocalizeParams",
    "TeleportParams",
    "Localizer",
    "ProjectionParams",
    "QueryAligner",
    "Recognized",
    "ViewMatch",
    "ViewMatcher",
    "aspect_margins",
    "check_method",
    "format_summary",
    "heading_errors",
    "kidnap_report",
    "localize_dataset",
    "odometry_increments",
    "position_errors",
    "reidentify",
    "robust_project",
    "score",
    "true_aspects",
    "truncated_errors",
    "turned_heading",
    "write_localize_csv",
]
