"""hierloc: appearance-based robot localization with a hierarchy of topological maps.

Implements Stivec, Jogan & Leonardis, "Unsupervised Learning of a Hierarchy of
Topological Maps Using Omnidirectional Images" and the robust,
incremental eigenspace framework of Jogan et al., "A Framework for Robust and
Incremental Self-localization of a Mobile Robot", with a Bayesian
layer on top.  One stage of the data flow per sub-package; see README.md.
"""

from importlib.metadata import PackageNotFoundError, version

from hierloc._util import HierlocError, as_generator

try:
    __version__ = version("hierloc")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = ["HierlocError", "as_generator", "__version__"]
