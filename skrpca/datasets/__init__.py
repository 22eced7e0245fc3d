"""Pose sets: the TOSCA and Sumner horses, and a synthetic articulated shape.

Each loader returns a :class:`~sklearn.utils.Bunch` with ``vertices`` of
shape ``(n_poses, n_vertices, 3)``, one ``faces`` array shared by all poses,
and the pose ``names``. :func:`make_articulated` needs no data file.
"""

from ._loaders import load_sumner_horse, load_tosca_horse
from ._sphere import make_icosphere
from ._synthetic import make_articulated

__all__ = ["load_tosca_horse", "load_sumner_horse", "make_articulated", "make_icosphere"]
