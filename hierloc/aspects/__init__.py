"""hierloc.aspects: visual aspects by multiple eigenspaces and transitional fields.

Implements Stivec, Jogan & Leonardis, Section 2.1 (recover-and-select multiple
eigenspaces of Leonardis, Bischof & Maver 2002: growing, MDL selection) and Section 2.2
(transitional fields).
"""

from hierloc.aspects.build import Aspects, build_aspects
from hierloc.aspects.grow import (
    Hypothesis,
    MESResult,
    estimate_noise,
    grow_hypotheses,
    make_workspace,
    multiple_eigenspaces,
    noise_scale,
)
from hierloc.aspects.noise import rotation_change, sensor_noise
from hierloc.aspects.params import AspectParams, AssignParams, NoiseScaleParams, TabuParams
from hierloc.aspects.select import build_q, maximize_qubo, savings, select_hypotheses
from hierloc.aspects.transitional import (
    aspect_eigenspaces,
    relabel_by_first_appearance,
    transitional_fields,
)

__all__ = [
    "AspectParams",
    "Aspects",
    "AssignParams",
    "Hypothesis",
    "MESResult",
    "NoiseScaleParams",
    "TabuParams",
    "aspect_eigenspaces",
    "build_aspects",
    "build_q",
    "estimate_noise",
    "grow_hypotheses",
    "make_workspace",
    "maximize_qubo",
    "multiple_eigenspaces",
    "noise_scale",
    "relabel_by_first_appearance",
    "rotation_change",
    "savings",
    "select_hypotheses",
    "sensor_noise",
    "transitional_fields",
]
