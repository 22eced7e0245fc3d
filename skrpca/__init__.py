"""Regularized PCA of functions on meshes and point clouds.

``RegularizedPCA`` finds the ``A``-orthonormal basis that best represents a
few sample functions on a surface while staying smooth under its
Laplace-Beltrami operator (Aflalo & Kimmel, 2017). ``Laplacian`` holds the
operator; ``cotangent_laplacian`` and ``knn_laplacian`` build it from a mesh
or a point cloud. The shape helpers turn poses of one surface into samples
and back, and ``skrpca.datasets`` holds pose sets to try it on.
"""

from ._cotangent import cotangent_laplacian
from ._cv import RegularizedPCACV
from ._estimator import RegularizedPCA
from ._io import write_mesh
from ._knn import knn_laplacian
from ._laplacian import Laplacian, path_laplacian
from ._scoring import (
    completion_mask,
    completion_score,
    explained_variance_score,
    generalization_score,
    log_likelihood_score,
    specificity_score,
)
from ._selection import mu_between_scores
from ._operators import ConvergenceError, set_num_threads
from ._plotting import plot_mesh
from ._shapes import (
    patch_around,
    pose_groups,
    poses_to_samples,
    procrustes_align,
    read_mesh,
    read_meshes,
    relative_rms_error,
    samples_to_poses,
)
from . import datasets

__version__ = "0.1.0"

__all__ = [
    "ConvergenceError",
    "Laplacian",
    "RegularizedPCA",
    "RegularizedPCACV",
    "path_laplacian",
    "cotangent_laplacian",
    "knn_laplacian",
    "poses_to_samples",
    "samples_to_poses",
    "pose_groups",
    "patch_around",
    "procrustes_align",
    "relative_rms_error",
    "read_mesh",
    "read_meshes",
    "write_mesh",
    "plot_mesh",
    "datasets",
    "log_likelihood_score",
    "generalization_score",
    "explained_variance_score",
    "specificity_score",
    "completion_score",
    "completion_mask",
    "mu_between_scores",
    "set_num_threads",
    "__version__",
]
