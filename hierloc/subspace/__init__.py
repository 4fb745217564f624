"""hierloc.subspace: the eigenspace toolkit.

* :mod:`.eigenspace` batch eigenspace, energy / MDL dimension (Štivec et al. Sect. 2.1, 3.2;
  Jogan et al. Sect. 2.2)
* :mod:`.incremental` incremental eigenspace with coefficient update (Artac, Jogan &
  Leonardis 2002; Jogan et al. Sect. 3.3)
* :mod:`.robust` robust coefficients by hypothesize-and-select (Leonardis & Bischof 2000;
  Jogan et al. Sect. 3.2, Štivec et al. Sect. 3.2)
* :mod:`.empca` EM-PCA with missing pixels, robust PCA (Roweis 1998; Jogan et al. Sect. 3.1)
* :mod:`.filtered` filtered eigenspaces for illumination (Jogan et al. 2002; Jogan et al.
  Sect. 3.2)
* :mod:`.spinning` eigenspace of spinning images (Jogan & Leonardis; Jogan et al. Sect. 3.1)
* :mod:`.robust_fast` the same hypothesize-and-select robust coefficients with settings for a
  query stream (fewer, smaller hypotheses), used by localization and its calibration
"""

from hierloc.subspace.eigenspace import (
    Eigenspace,
    as_image_matrix,
    as_image_vector,
    fit_eigenspace,
    fix_signs,
    mdl_description_length,
)
from hierloc.subspace.empca import em_pca, robust_em_pca
from hierloc.subspace.filtered import (
    FilterBank,
    filter_images,
    filtered_basis,
    filtered_coefficients,
)
from hierloc.subspace.incremental import IncrementalEigenspace
from hierloc.subspace.robust import (
    EigenspaceStack,
    RobustMultiResult,
    RobustParams,
    RobustResult,
    pad_bases,
    project,
    residual_scale,
    robust_coefficients,
    robust_coefficients_multi,
)
from hierloc.subspace.robust_fast import (
    ProjectionParams,
    ProjectionResult,
    inlier_errors,
    robust_project,
    truncated_errors,
)
from hierloc.subspace.spinning import SpinningEigenspace

__all__ = [
    "Eigenspace",
    "EigenspaceStack",
    "FilterBank",
    "IncrementalEigenspace",
    "ProjectionParams",
    "ProjectionResult",
    "RobustMultiResult",
    "RobustParams",
    "RobustResult",
    "SpinningEigenspace",
    "as_image_matrix",
    "as_image_vector",
    "em_pca",
    "filter_images",
    "filtered_basis",
    "filtered_coefficients",
    "fit_eigenspace",
    "fix_signs",
    "inlier_errors",
    "mdl_description_length",
    "pad_bases",
    "project",
    "residual_scale",
    "robust_coefficients",
    "robust_coefficients_multi",
    "robust_em_pca",
    "robust_project",
    "truncated_errors",
]
