"""Regularized PCA of functions on meshes and point clouds.

``RegularizedPCA`` finds the ``A``-orthonormal basis that best represents a
few sample functions on a surface while staying smooth under its
Laplace-Beltrami operator (Aflalo & Kimmel, 2017). ``Laplacian`` holds the
operator; ``cotangent_laplacian`` and ``knn_laplacian`` build it from a mesh
or a point cloud.
"""

from ._estimator import RegularizedPCA
from ._laplacian import Laplacian, path_laplacian
from ._solvers import ConvergenceError

__version__ = "0.1.0"

__all__ = [
    "ConvergenceError",
    "Laplacian",
    "RegularizedPCA",
    "path_laplacian",
    "__version__",
]
