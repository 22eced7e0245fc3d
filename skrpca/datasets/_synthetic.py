"""A synthetic articulated shape: a four-legged tube body posed by skinning."""

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation
from sklearn.utils import Bunch, check_random_state

from .._validation import check_int

__all__ = ["make_articulated"]

# The rest shape, in body units (the body is 6 long and 2 thick), as boxes of
# voxels: (name, x range, y range, z range). Boxes touch face to face only, so
# the boundary of their union is a closed 2-manifold of genus 0.
_LEG_X = {"front": (0.3, 1.1), "back": (4.9, 5.7)}
_BOXES_UNITS = {
    "body": ((0.0, 6.0), (0.0, 2.0), (3.0, 5.0)),
    "neck": ((0.0, 1.0), (0.5, 1.5), (5.0, 7.0)),
    "head": ((-1.5, 1.0), (0.5, 1.5), (7.0, 8.0)),
    "tail": ((6.0, 7.5), (0.6, 1.4), (3.9, 4.7)),
}

# Joints: (name, chain, distance of the pivot along the chain's axis, and the
# largest angle about x, y and z as fractions of max_angle).
_JOINTS = [
    ("hip", "leg", 0.45, (0.2, 1.0, 0.0)),
    ("knee", "leg", 1.6, (0.0, 1.0, 0.0)),
    ("neck", "neck", 0.45, (0.0, 0.7, 1.0)),
    ("head", "neck", 1.6, (0.0, 0.7, 0.7)),
    ("tail", "tail", 0.45, (0.0, 1.0, 1.0)),
]
_SMOOTHING_STEPS_PER_VOXEL = 6
_BLEND = 0.4  # half-width of the blend between two bones along a chain, in body units

_DESCR = """\
Synthetic articulated shape
---------------------------
A closed, genus-0 triangle mesh of a four-legged animal (a tube body with
four two-bone legs, a neck with a head, and a tail), posed by linear-blend
skinning with seeded random joint angles. One connectivity for all poses.
"""


def _grid_boxes(resolution):
    """Voxel index ranges of the boxes at ``resolution`` voxels per body unit."""
    r = resolution
    leg = max(2, round(0.7 * r))  # leg width in voxels; left and right legs stay apart
    boxes = {}
    for name, ranges in _BOXES_UNITS.items():
        boxes[name] = [(round(lo * r), max(round(hi * r), round(lo * r) + 2)) for lo, hi in ranges]
    for end, (x_lo, x_hi) in _LEG_X.items():
        x0 = round(x_lo * r)
        x = (x0, x0 + leg)
        boxes[f"{end}-left-leg"] = [x, (0, leg), (0, 3 * r)]
        boxes[f"{end}-right-leg"] = [x, (2 * r - leg, 2 * r), (0, 3 * r)]
    return boxes


def _voxel_surface(occupied):
    """Vertices and outward-oriented quads of the boundary of a voxel set."""
    padded = np.pad(occupied, 1)
    quads = []
    # For each axis, the unit square of a face in the plane of the two other
    # axes, ordered counter-clockwise seen from the +axis side.
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        square = np.zeros((4, 3), dtype=np.intp)
        square[[1, 2], u] = 1
        square[[2, 3], v] = 1
        for sign in (1, -1):
            shifted = np.roll(padded, -sign, axis=axis)
            cells = np.argwhere(padded & ~shifted)  # filled cell, empty neighbour
            corner = cells.copy()
            if sign > 0:
                corner[:, axis] += 1
            order = square if sign > 0 else square[::-1]
            quads.append(corner[:, None, :] + order[None, :, :])
    corners = np.concatenate(quads).reshape(-1, 3)
    points, inverse = np.unique(corners, axis=0, return_inverse=True)
    return points.astype(np.float64) - 1.0, inverse.reshape(-1, 4)


def _uniform_adjacency(edges, n_vertices):
    """The averaging operator over the neighbours along ``edges`` (row-stochastic)."""
    adjacency = sp.coo_matrix(
        (np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices)
    ).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    return sp.diags(1.0 / degree) @ adjacency


def _vertex_normals(vertices, faces):
    corners = vertices[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_normals)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _chains(boxes, resolution):
    """The kinematic chains (legs, neck with head, tail) of the voxel boxes.

    Returns a list of ``(name, kind, origin, direction, region)``: the chain
    leaves the body at ``origin`` along ``direction`` (body units), and
    ``region(points)`` tells which rest points lie beyond the body on it.
    """
    units = {name: np.array(box, dtype=np.float64) / resolution for name, box in boxes.items()}
    body = units["body"]
    chains = []
    legs = [name for name in units if name.endswith("-leg")]
    centres = np.array([units[name][:2].mean(axis=1) for name in legs])

    def leg_region(index):
        def region(points):
            nearest = np.argmin(
                np.linalg.norm(points[:, None, :2] - centres[None], axis=2), axis=1
            )
            return (points[:, 2] < body[2, 0]) & (nearest == index)

        return region

    for index, name in enumerate(legs):
        origin = np.array([*centres[index], body[2, 0]])
        chains.append((name, "leg", origin, np.array([0.0, 0.0, -1.0]), leg_region(index)))
    neck = units["neck"]
    chains.append((
        "neck", "neck", np.array([*neck[:2].mean(axis=1), body[2, 1]]),
        np.array([0.0, 0.0, 1.0]), lambda points: points[:, 2] > body[2, 1],
    ))
    tail = units["tail"]
    chains.append((
        "tail", "tail", np.array([body[0, 1], *tail[1:].mean(axis=1)]),
        np.array([1.0, 0.0, 0.0]), lambda points: points[:, 0] > body[0, 1],
    ))
    return chains


def _skinning(block, boxes, resolution):
    """Skinning weights and joints of the rest points ``block`` (body units).

    Along each chain, the bone beyond a joint takes over from the bone before
    it across ``[pivot - blend, pivot + blend]`` of the distance along the
    chain; every pivot lies at least ``blend`` beyond the body, so the body's
    own points keep weight one on the body.
    """
    bone_names, columns, joints = ["body"], [np.zeros(len(block))], []
    for name, kind, origin, direction, region in _chains(boxes, resolution):
        members = region(block)
        t = (block - origin) @ direction
        parent = 0
        prefix = name[: -len("-leg")] + "-" if kind == "leg" else ""
        for joint, joint_kind, distance, fractions in _JOINTS:
            if joint_kind != kind:
                continue
            beyond = np.where(members, _smoothstep((t - distance + _BLEND) / (2 * _BLEND)), 0.0)
            columns[parent] = columns[parent] - beyond
            columns.append(beyond)
            bone_names.append(prefix + joint)
            joints.append((origin + distance * direction, np.array(fractions), parent))
            parent = len(bone_names) - 1
    weights = np.column_stack(columns)
    weights[:, 0] += 1.0
    return np.clip(weights, 0.0, 1.0), bone_names, joints


def make_articulated(
    n_poses=8,
    *,
    resolution=4,
    max_angle=40.0,
    detail=0.03,
    include_rest=True,
    random_state=None,
):
    """Make a synthetic articulated shape in several poses.

    A four-legged animal: a tube body (6 long, 2 thick, in body units), four
    legs of two bones each, a neck carrying a head, and a tail. The rest
    surface is the boundary of a union of boxes of voxels, smoothed (Taubin's
    volume-preserving smoothing) into a rounded, closed, genus-0 triangle
    mesh with near-regular triangles, and given fine detail (a fixed bumpy
    displacement along the normals). Each pose bends the joints (hips and
    knees, the base of the neck and the head, the tail) by seeded random
    angles, through linear-blend skinning with smooth weights, so that all
    poses share one connectivity and vertex ``i`` is the same point of the
    body in every pose. ``z`` points up, ``x`` runs from the head to the
    tail, the feet rest at ``z = 0`` in the rest pose.

    Parameters
    ----------
    n_poses : int, default=8
        Number of poses, at least 1.
    resolution : int, default=4
        Voxels per body unit, at least 3; the number of vertices grows as
        its square (about 1,800 at 4, 4,000 at 6, 16,000 at 12).
    max_angle : float, default=40.0
        The largest joint angle, in degrees. Each joint turns about up to
        three axes by angles drawn uniformly in ``[-a, a]``, ``a`` a fixed
        fraction (up to 1) of ``max_angle`` per joint and axis.
    detail : float, default=0.03
        Amplitude of the fine detail, in body units (the body is 2 thick);
        0 gives a smooth surface.
    include_rest : bool, default=True
        Make the first pose the rest pose (all joint angles zero).
    random_state : int, RandomState instance or None, default=None
        Seeds the detail and the joint angles; pass an int for the same
        shape and poses on every call.

    Returns
    -------
    data : :class:`~sklearn.utils.Bunch`
        Dictionary-like object with the attributes

        vertices : ndarray of shape (n_poses, n_vertices, 3)
            The posed surfaces.
        faces : ndarray of shape (n_faces, 3)
            Triangles, outward oriented, shared by all poses.
        names : ndarray of shape (n_poses,)
            ``"rest"``, ``"pose-1"``, ``"pose-2"``... with ``include_rest``,
            else ``"pose-0"``, ``"pose-1"``...
        rest_vertices : ndarray of shape (n_vertices, 3)
            The unposed surface.
        skinning_weights : ndarray of shape (n_vertices, n_bones)
            Nonnegative weights summing to one per vertex.
        bone_names : list of str
            ``"body"`` first, then the bone of each joint.
        joint_rotations : ndarray of shape (n_poses, n_bones - 1, 3)
            The rotation (a rotation vector, radians) of each joint (the
            parent end of bone ``k + 1``) in each pose.
        DESCR : str
            A description.

    See Also
    --------
    load_tosca_horse : Real poses of a horse.

    Examples
    --------
    >>> from skrpca.datasets import make_articulated
    >>> shape = make_articulated(n_poses=3, resolution=3, random_state=0)
    >>> shape.vertices.shape[0], shape.faces.shape[1]
    (3, 3)
    >>> shape.names.tolist()
    ['rest', 'pose-1', 'pose-2']
    """
    n_poses = check_int(n_poses, "n_poses", minimum=1)
    resolution = check_int(resolution, "resolution", minimum=3)
    if not isinstance(include_rest, (bool, np.bool_)):
        raise TypeError(
            f"include_rest must be True or False, got {type(include_rest).__name__}.")
    for value, name in ((max_angle, "max_angle"), (detail, "detail")):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise TypeError(f"{name} must be a real number, got {type(value).__name__}.")
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be finite and >= 0, got {value}.")
    # Separate streams for the shape and the poses, so that one does not shift the other.
    shape_seed, pose_seed = check_random_state(random_state).randint(0, 2**31 - 1, size=2)

    # Rest surface: the boundary of the voxel union, as triangles.
    boxes = _grid_boxes(resolution)
    lows = np.min([[lo for lo, _ in box] for box in boxes.values()], axis=0)
    highs = np.max([[hi for _, hi in box] for box in boxes.values()], axis=0)
    occupied = np.zeros(highs - lows, dtype=bool)
    for box in boxes.values():
        (x0, x1), (y0, y1), (z0, z1) = (np.array(box) - lows[:, None]).tolist()
        occupied[x0:x1, y0:y1, z0:z1] = True
    grid_points, quads = _voxel_surface(occupied)
    block = (grid_points + lows) / resolution  # in body units
    n_vertices = len(block)

    # Taubin smoothing (over the quads' edges) rounds the boxes without
    # shrinking them; each quad is then split along its shorter diagonal.
    quad_edges = np.concatenate([quads[:, [k, (k + 1) % 4]] for k in range(4)])
    average = _uniform_adjacency(quad_edges, n_vertices)
    rest = block.copy()
    for _ in range(_SMOOTHING_STEPS_PER_VOXEL * resolution + 10):
        rest += 0.6 * (average @ rest - rest)
        rest -= 0.63 * (average @ rest - rest)
    first = np.linalg.norm(rest[quads[:, 0]] - rest[quads[:, 2]], axis=1)
    second = np.linalg.norm(rest[quads[:, 1]] - rest[quads[:, 3]], axis=1)
    split = np.where((first <= second)[:, None], [[0, 1, 2, 0, 2, 3]], [[0, 1, 3, 1, 2, 3]])
    faces = np.take_along_axis(quads, split, axis=1).reshape(-1, 3)

    # Fine detail: a fixed bumpy field along the normals, seeded.
    if detail > 0:
        rng = np.random.default_rng(shape_seed)
        frequencies = rng.normal(size=(6, 3))
        frequencies *= 2 * np.pi / 1.2 / np.linalg.norm(frequencies, axis=1, keepdims=True)
        phases = rng.uniform(0, 2 * np.pi, size=6)
        bumps = np.sin(block @ frequencies.T + phases).sum(axis=1) / np.sqrt(3.0)
        rest += detail * bumps[:, None] * _vertex_normals(rest, faces)

    weights, bone_names, joints = _skinning(block, boxes, resolution)

    # Poses: random joint rotations composed down each chain.
    limits = np.radians(max_angle) * np.array([fractions for _, fractions, _ in joints])
    rotations = np.random.default_rng(pose_seed).uniform(-1.0, 1.0, size=(n_poses,) + limits.shape) * limits
    if include_rest:
        rotations[0] = 0.0
    vertices = np.empty((n_poses, n_vertices, 3))
    homogeneous = np.hstack([rest, np.ones((n_vertices, 1))])
    for p in range(n_poses):
        transforms = [np.eye(4)]
        for j, (pivot, _, parent) in enumerate(joints):
            local = np.eye(4)
            local[:3, :3] = Rotation.from_rotvec(rotations[p, j]).as_matrix()
            local[:3, 3] = pivot - local[:3, :3] @ pivot
            transforms.append(transforms[parent] @ local)
        blended = np.einsum("vb,bij->vij", weights, np.array(transforms))
        vertices[p] = np.einsum("vij,vj->vi", blended, homogeneous)[:, :3]

    # Rest pose centred in x and y, feet at z = 0.
    shift = np.array([*(-0.5 * (rest.min(0) + rest.max(0)))[:2], -rest[:, 2].min()])
    names = [f"pose-{p}" for p in range(n_poses)]
    if include_rest:
        names[0] = "rest"
    return Bunch(
        vertices=vertices + shift,
        faces=faces.astype(np.intp),
        names=np.array(names),
        rest_vertices=rest + shift,
        skinning_weights=weights,
        bone_names=bone_names,
        joint_rotations=rotations,
        DESCR=_DESCR,
    )
