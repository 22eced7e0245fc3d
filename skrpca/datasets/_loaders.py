"""Loaders for the pose sets shipped with the package (TOSCA and Sumner horses)."""

from importlib import resources

import zipfile

import numpy as np
from sklearn.utils import Bunch

__all__ = ["load_tosca_horse", "load_sumner_horse"]

_FILES = {"tosca": "tosca_horse.npz", "sumner": "sumner_horse.npz"}

_TOSCA_DESCR = """\
TOSCA horse
-----------
One horse in 8 poses (horse0, horse5, horse6, horse7, horse10, horse14,
horse15, horse17), 19,248 vertices and 38,492 triangles shared by all poses;
watertight. From the TOSCA high-resolution data set: A. M. Bronstein,
M. M. Bronstein and R. Kimmel, *Numerical Geometry of Non-Rigid Shapes*,
Springer, 2008. The copy used is the one in the public GitHub repository
vishwesh96/Deformation-transfer (folder data/, commit 1251795a). No data
license is stated; TOSCA is distributed by its authors for research use.
Shipped as example and test data only, with this citation.
"""

_SUMNER_DESCR = """\
Sumner horse
------------
One horse in 35 poses (reference-horse-poses, pose-1 .. pose-10, and the
gallop frames gallop-0001 .. gallop-0024), 8,431 vertices and 16,843
triangles shared by all poses; two small boundary loops (3 and 16 edges).
From R. W. Sumner and J. Popovic, *Deformation Transfer for Triangle
Meshes*, SIGGRAPH 2004; the rescaled copy in the public GitHub repository
CraGL/Hyperspectral-Inverse-Skinning (folder models/, commit c9ae7ad0).
Frames 25-48 of the original gallop repeat frames 1-24 and are left out.
No data license is stated; the original owners of the horse meshes are
listed as Curious Labs. Shipped as example and test data only, with this
citation.
"""


def _data_file(name):
    """The path of a shipped data file (it may be absent from a stripped install)."""
    return resources.files(__package__).joinpath("data", _FILES[name])


def _is_available(name):
    """Whether the data file of the named set (``"tosca"``, ``"sumner"``) is installed."""
    return _data_file(name).is_file()


def _load(name, descr):
    path = _data_file(name)
    if not path.is_file():
        raise FileNotFoundError(
            f"the {name} pose set ({_FILES[name]}) is not installed with this copy of "
            "skrpca; reinstall the package with its data, or use "
            "skrpca.datasets.make_articulated() for a synthetic pose set."
        )
    try:
        with path.open("rb") as stream:
            archive = np.load(stream, allow_pickle=False)
            if not isinstance(archive, np.lib.npyio.NpzFile):
                raise ValueError(f"it holds a single {type(archive).__name__}, where an "
                                 "archive of vertices, faces and names is stored")
            with archive:
                vertices, faces = archive["vertices"], archive["faces"]
                names = archive["names"].astype(str)
            if vertices.dtype.kind not in "iuf" or faces.dtype.kind not in "iu":
                raise ValueError(f"its vertices are {vertices.dtype} and its faces "
                                 f"{faces.dtype}, where real numbers and integers are stored")
            vertices, faces = vertices.astype(np.float64), faces.astype(np.intp)
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise _corrupt(name, path, f"it cannot be read ({type(exc).__name__}: {exc})") from None
    if vertices.ndim != 3 or vertices.shape[2] != 3 or not np.all(np.isfinite(vertices)):
        raise _corrupt(name, path, f"its vertices have shape {vertices.shape} or are not "
                       "all finite, where (n_poses, n_vertices, 3) finite numbers are stored")
    if (faces.ndim != 2 or faces.shape[1] != 3 or faces.size == 0
            or faces.min() < 0 or faces.max() >= vertices.shape[1]):
        raise _corrupt(name, path, "its faces are not triangles of its vertices")
    if names.shape != (vertices.shape[0],):
        raise _corrupt(name, path, f"it names {names.size} poses for {vertices.shape[0]}")
    return Bunch(vertices=vertices, faces=faces, names=names, DESCR=descr)


def _corrupt(name, path, reason):
    return ValueError(
        f"the {name} pose set's file {path} is corrupt: {reason}. Reinstall skrpca to "
        "restore it, or use skrpca.datasets.make_articulated() for a synthetic pose set.")


def load_tosca_horse():
    """Load the TOSCA horse: one connectivity, 8 poses.

    The data set of the paper's Figures 1 and 4. Vertex ``i`` is the same
    point of the horse in every pose. ``z`` points up, ``y`` runs from the
    tail to the head.

    =================   ======================
    Poses                                    8
    Vertices per pose                   19,248
    Triangles                           38,492
    Boundary                              none
    =================   ======================

    Returns
    -------
    data : :class:`~sklearn.utils.Bunch`
        Dictionary-like object with the attributes

        vertices : ndarray of shape (8, 19248, 3)
            Vertex coordinates of each pose (float64; stored as float32).
        faces : ndarray of shape (38492, 3)
            Triangles, shared by all poses.
        names : ndarray of shape (8,)
            Pose names, ``"horse0"``, ``"horse5"``, ...
        DESCR : str
            Provenance, citation and terms.

    See Also
    --------
    load_sumner_horse : A second horse, with a gallop sequence.
    make_articulated : A synthetic pose set that needs no data file.

    Notes
    -----
    From the TOSCA high-resolution data set (Bronstein, Bronstein and
    Kimmel, *Numerical Geometry of Non-Rigid Shapes*, 2008). No data license
    is stated; TOSCA is distributed by its authors for research use. It is
    shipped here as example and test data only (see ``DESCR`` and the
    datasets page of the documentation).

    Examples
    --------
    >>> from skrpca.datasets import load_tosca_horse
    >>> horse = load_tosca_horse()
    >>> horse.vertices.shape, horse.faces.shape
    ((8, 19248, 3), (38492, 3))
    >>> horse.names[:3].tolist()
    ['horse0', 'horse5', 'horse6']
    """
    return _load("tosca", _TOSCA_DESCR)


def load_sumner_horse():
    """Load the Sumner horse: one connectivity, 35 poses with a gallop.

    The reference pose, ten poses (``pose-1`` .. ``pose-10``) and 24 frames
    of a gallop (``gallop-0001`` .. ``gallop-0024``). Vertex ``i`` is the
    same point of the horse in every pose. ``y`` points up, ``z`` runs along
    the body.

    =================   ======================
    Poses                                   35
    Vertices per pose                    8,431
    Triangles                           16,843
    Boundary            two loops (3, 16 edges)
    =================   ======================

    Returns
    -------
    data : :class:`~sklearn.utils.Bunch`
        Dictionary-like object with the attributes

        vertices : ndarray of shape (35, 8431, 3)
            Vertex coordinates of each pose (float64; stored as float32).
        faces : ndarray of shape (16843, 3)
            Triangles, shared by all poses.
        names : ndarray of shape (35,)
            Pose names.
        DESCR : str
            Provenance, citation and terms.

    See Also
    --------
    load_tosca_horse : The paper's horse.
    make_articulated : A synthetic pose set that needs no data file.

    Notes
    -----
    From Sumner and Popovic, *Deformation Transfer for Triangle Meshes*,
    SIGGRAPH 2004 (a rescaled copy). No data license is stated; the
    original owners of the meshes are listed as Curious Labs. It is shipped
    here as example and test data only (see ``DESCR``).

    Examples
    --------
    >>> from skrpca.datasets import load_sumner_horse
    >>> horse = load_sumner_horse()
    >>> horse.vertices.shape
    (35, 8431, 3)
    >>> int(sum(name.startswith("gallop") for name in horse.names))
    24
    """
    return _load("sumner", _SUMNER_DESCR)
