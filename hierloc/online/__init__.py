"""hierloc.online: mapping while localizing, and extending a map with a new run.

Jogan et al., Section 3.3 (incremental eigenspaces used "from the very first moment of the
exploration", images discarded once encoded, the model segmented into submodels by a multiple
eigenspace growing procedure) on the hierarchical map of Štivec et al. (Sections 2.1-2.3, Appendix
A), and Štivec et al.'s future work (Sect. 4: augmenting an existing map with novel information).

    from hierloc.online import OnlineMapper, OnlineParams, build_online, extend_map
    hmap, trace = build_online(read_dataset("run", split="train"), OnlineParams(), seed=0)
"""

from hierloc.online.build import build_online, extend_map, run_dataset, source_of_dataset, to_map
from hierloc.online.mapper import FrameResult, OnlineMapper
from hierloc.online.params import GlobalSpaceParams, OnlineParams, RevisitParams

__all__ = ["FrameResult", "GlobalSpaceParams", "OnlineMapper", "OnlineParams", "RevisitParams",
           "build_online", "extend_map", "run_dataset", "source_of_dataset", "to_map"]
