"""Comfort metrics of a seating surface (thesis sec. 4.4, table 4.1).

The body is supported only where it is close to the surface: the reaction forces of eq. 4.8
are recomputed with the contact set restricted to body vertices within ``contact_distance``
of the surface ("the subset of body vertices that lie within a certain distance to the
corresponding generated surface"), and table 4.1's moment and pressure columns are read off
the result. The distance is to the surface's faces, not to its closest vertex: a vertex
distance depends on how finely the surface is sampled, and a seat whose vertices also cover
the walls down to the ground (ours) has about twice the edge length under the body of a flat
patch with as many vertices — at 3.7 cm edges a body vertex resting on a face can be more
than 3 cm from every vertex (lounge: 446 body vertices within 3 cm of our faces, 289 of
its vertices). The average distance is to the closest surface vertex, as table 4.1 defines it,
and is taken over the body vertices the seat should support, wherever the surface is: averaged
over the contact set alone it could never exceed ``contact_distance`` and would reward a
surface for missing the body (the thesis' values, 3-10 cm, are over the supported
vertices).
"""

import jax
import numpy as np
from jaxtyping import Array, Bool, Float, Int
from scipy.spatial import cKDTree

from ergojax.body.types import PosedBody
from ergojax.errors import RangeError, ShapeError
from ergojax.pressure import reaction_forces, supportable

_jit_reactions = jax.jit(reaction_forces, static_argnames=("lam", "mu"))


def _segment_distance(P, a, b):
    """Distance from points P to segments (a, b), row by row [n, 3] → [n]."""
    e = b - a
    t = np.clip(np.sum((P - a) * e, -1) / np.maximum(np.sum(e * e, -1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * e), axis=-1)


def surface_distances(points: np.ndarray, V: np.ndarray, F: np.ndarray, *, within: float):
    """Distance from each point to the closest point of the faces F of V, exact up to ``within``.

    Quads are split along their 0-2 diagonal (the fine fitted surface's quads are close to
    planar). Only point-triangle pairs whose centroid lies within ``within`` plus the
    triangle's radius about its centroid are measured (a k-d tree over the points); a point
    with none gets +inf, so every finite distance is exact and every distance below
    ``within`` is found. Host NumPy and SciPy.

    Args:
        points: [P, 3]. V: surface vertices [S, 3]. F: faces [T, 3] or [T, 4].
        within: distances below this are exact (m).

    Returns:
        Distances [P] (m), +inf where the surface is farther than ``within``.
    """
    points, V, F = (np.asarray(a, np.float64) for a in (points, V, F))
    F = F.astype(np.int64)
    tris = F if F.shape[1] == 3 else np.concatenate([F[:, [0, 1, 2]], F[:, [0, 2, 3]]])
    corners = V[tris]  # [T, 3, 3]
    centroid = corners.mean(1)
    radius = np.linalg.norm(corners - centroid[:, None], axis=-1).max(1)
    lists = cKDTree(points).query_ball_point(centroid, within + radius)
    count = np.fromiter((len(x) for x in lists), np.int64, len(tris))
    distance = np.full(len(points), np.inf)
    if not count.sum():
        return distance
    tri = np.repeat(np.arange(len(tris)), count)
    point = np.concatenate([np.asarray(x, np.int64) for x in lists if x])
    P, a, b, c = points[point], *(corners[tri, k] for k in range(3))
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    nn = np.sum(n * n, -1)
    flat = nn > 1e-24 * np.maximum(np.sum(ab * ab, -1) * np.sum(ac * ac, -1), 1e-300)
    n_unit = n / np.sqrt(np.where(flat, nn, 1.0))[:, None]
    ap = P - a
    height = np.sum(ap * n_unit, -1)
    q = ap - height[:, None] * n_unit  # the projection into the plane, relative to a
    # Inside iff the projection is on the inner side of all three edges (same sign as n).
    inside = flat & (np.sum(np.cross(ab, q) * n, -1) >= 0)
    inside &= np.sum(np.cross(c - b, q - ab) * n, -1) >= 0
    inside &= np.sum(np.cross(-ac, q - ac) * n, -1) >= 0
    rim = np.minimum(_segment_distance(P, a, b), _segment_distance(P, b, c))
    rim = np.minimum(rim, _segment_distance(P, c, a))
    np.minimum.at(distance, point, np.where(inside, np.abs(height), rim))
    return distance


def supported_reactions(posed: PosedBody, contact: Bool[Array, " V"], *, lam=0.013, mu=0.5):
    """`ergojax.pressure.reaction_forces` on the contact set ``contact``, under jit.

    The mask is traced, so every contact set of a body (the pipeline's default set, the
    metrics' set of any surface) shares one compiled solve over all V vertices, instead of
    one compile per contact-set size (`reaction_forces` compacts concrete masks); once
    compiled it is as fast. ``lam`` and ``mu`` are always passed, so calls share the cache.
    """
    return _jit_reactions(posed, contact, lam=lam, mu=mu)


def comfort_metrics(
    posed: PosedBody,
    surface_V: Float[Array, "S 3"],
    surface_F: Int[Array, "T k"],
    *,
    contact_distance: float = 0.03,
    lam: float = 0.013,
    mu: float = 0.5,
    supported: Bool[Array, " V"] | None = None,
) -> dict:
    """Table 4.1's comfort measures of a posed body on a surface (sec. 4.4).

    Args:
        posed: the posed body.
        surface_V: surface vertices [S, 3] (e.g. the subdivided, fitted seat).
        surface_F: its faces [T, 3] or [T, 4].
        contact_distance: body vertices closer than this to the surface's faces, and facing
            down or sideways, are the contact vertices (m).
        lam, mu: λ and μ of `ergojax.pressure.reaction_forces`.
        supported: the body vertices the seat should carry [V] (bool), over which the
            average distance is taken; default every vertex facing down or sideways
            (`ergojax.pressure.supportable`). `seat_pipeline` passes the supported parts'
            vertices that carry load when the body is perfectly supported.

    Returns:
        A dict: ``avg_distance`` (m, ``supported`` vertices to their closest surface vertex),
        ``avg_moment`` and ``max_moment`` (N·m, norms of the 20 joint moments),
        ``avg_pressure`` and ``max_pressure`` (N/m², over the contact vertices),
        ``n_supported`` (contact vertices), ``status`` (the reaction solve's status, 0 =
        solved) and ``reactions`` (the `Reactions`; its ``contact`` is the contact set).

    Raises:
        ShapeError: malformed surface arrays.
        RangeError: no body vertex lies within ``contact_distance`` of the surface.
    """
    surface_V = np.asarray(surface_V)
    surface_F = np.asarray(surface_F)
    if surface_V.ndim != 2 or surface_V.shape[1] != 3 or surface_V.shape[0] == 0:
        raise ShapeError(f"surface_V must be [S, 3] with S > 0, got {tuple(surface_V.shape)}.")
    if surface_F.ndim != 2 or surface_F.shape[1] not in (3, 4):
        raise ShapeError(f"surface_F must be [T, 3] or [T, 4], got {surface_F.shape}.")
    if surface_F.size and (surface_F.min() < 0 or surface_F.max() >= surface_V.shape[0]):
        raise ShapeError("surface_F indexes vertices outside surface_V.")
    if not contact_distance > 0:
        raise RangeError(f"contact_distance must be positive (m), got {contact_distance}.")
    n = posed.vertices.shape[0]
    normals = np.asarray(posed.normals)
    supported = supportable(normals) if supported is None else np.asarray(supported)
    if supported.shape != (n,) or supported.dtype != np.bool_ or not supported.any():
        raise ShapeError(
            f"supported must be a boolean mask of the {n} body vertices with at least one True."
        )
    body_V, surface_V = np.asarray(posed.vertices), np.asarray(surface_V, np.float64)
    distance, _ = cKDTree(surface_V).query(body_V)  # to the closest surface vertex
    down = supportable(normals)
    gap = np.full(n, np.inf)
    gap[down] = surface_distances(body_V[down], surface_V, surface_F, within=contact_distance)
    contact = gap < contact_distance
    n_supported = int(contact.sum())
    if n_supported == 0:
        raise RangeError(
            f"no body vertex lies within {contact_distance} m of the surface; move the surface "
            "under the body or raise contact_distance."
        )
    reactions = supported_reactions(posed, contact, lam=lam, mu=mu)
    moment = np.linalg.norm(np.asarray(reactions.joint_moment), axis=1)
    pressure = np.asarray(reactions.pressure)[contact]
    supported_distance = distance[supported]
    return {
        "avg_distance": float(supported_distance.mean()),
        "avg_moment": float(moment.mean()),
        "max_moment": float(moment.max()),
        "avg_pressure": float(pressure.mean()),
        "max_pressure": float(pressure.max()),
        "n_supported": n_supported,
        "status": int(reactions.status),
        "reactions": reactions,
    }
