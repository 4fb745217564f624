"""Topological maps by a physical force model (Štivec et al., Section 2.3 and Fig. 6-9).

``forces``: the forces of eqs. (2)-(7); ``anneal``: the annealed layout, merging and
loop-closure candidates; ``hierarchy``: the top-level graph of aspects, the hierarchical
(top level, then one layout per aspect, in parallel) and the flat layouts.
"""

from hierloc.topology.anneal import (
    Layout,
    initial_layout,
    layout,
    loop_candidates,
    merge_groups,
    merge_pairs,
    pair_lengths,
    pass_candidates,
    pass_labels_from_edges,
    piece_ties,
)
from hierloc.topology.forces import (
    AnnealParams,
    ForceModel,
    ForceParams,
    MergeParams,
    attractive_forces,
    loop_closing_forces,
    loop_rest_lengths,
    repulsion_exclusions,
    repulsive_forces,
    rotational_forces,
    total_forces,
)
from hierloc.topology.hierarchy import (
    HierLayout,
    LoopParams,
    TopGraph,
    bottom_graph,
    bottom_springs,
    claims_one_place,
    flat_layout,
    hierarchical_layout,
    layout_offsets,
    same_place,
    top_level_graph,
    top_level_layout,
)

__all__ = [
    "AnnealParams",
    "ForceModel",
    "ForceParams",
    "MergeParams",
    "Layout",
    "LoopParams",
    "TopGraph",
    "HierLayout",
    "attractive_forces",
    "repulsive_forces",
    "rotational_forces",
    "loop_closing_forces",
    "repulsion_exclusions",
    "total_forces",
    "initial_layout",
    "layout",
    "merge_pairs",
    "merge_groups",
    "loop_candidates",
    "pass_candidates",
    "pass_labels_from_edges",
    "piece_ties",
    "pair_lengths",
    "loop_rest_lengths",
    "top_level_graph",
    "layout_offsets",
    "top_level_layout",
    "bottom_graph",
    "bottom_springs",
    "same_place",
    "claims_one_place",
    "hierarchical_layout",
    "flat_layout",
]
