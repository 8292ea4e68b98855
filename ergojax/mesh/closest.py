"""Closest-vertex queries (brute force in bounded memory, or by vertex groups with an exact
bound) and point-to-tangent-plane distances (sec. 3.4-3.5)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ergojax.errors import RangeError, ShapeError
from ergojax.mesh._safe import safe_norm


def closest_vertices(
    points: Float[Array, "P 3"], V: Float[Array, "V 3"], *, chunk: int = 256
) -> tuple[Int[Array, " P"], Float[Array, " P"]]:
    """Index of, and distance to, the vertex of `V` closest to each point (brute force).

    The points are processed `chunk` at a time with `lax.map`, so memory is O(chunk · V)
    whatever the number of points (20k × 20k in float64 with `chunk=256`: 41 MB per step).
    Each chunk ranks vertices by |p − v|² = |p|² − 2 p·v + |v|² (one matrix product, after
    centring both sets on the mean of `V` to limit cancellation), then recomputes the distance
    of the winner directly, so distances are exact and differentiable in `points` and `V`;
    among equally close vertices the lowest index wins.
    This is the nearest-neighbour assignment of the surface fitting (algorithm 3.1, step 3)
    and pose relaxation (sec. 3.5). Jit-able; `chunk` is static.

    Args:
        points: query points [P, 3].
        V: vertex positions [V, 3], at least one.
        chunk: number of points per step (a positive int).

    Returns:
        `(index, distance)`: closest vertex [P] (int32) and Euclidean distance [P].

    Raises:
        ShapeError: `points` or `V` is not [n, 3] floating point, or `V` is empty.
        RangeError: `chunk` is not a positive integer.
    """
    points, V = jnp.asarray(points), jnp.asarray(V)
    for name, array in (("points", points), ("V", V)):
        if array.ndim != 2 or array.shape[1] != 3:
            raise ShapeError(f"{name} must have shape [n, 3], got {tuple(array.shape)}.")
        if not jnp.issubdtype(array.dtype, jnp.floating):
            raise ShapeError(f"{name} must be floating point, got dtype {array.dtype}.")
    if V.shape[0] == 0:
        raise ShapeError("V has no vertices; pass at least one vertex to search.")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise RangeError(f"chunk must be a positive int, got {chunk!r}.")
    return _closest_vertices(points, V, max(1, min(chunk, points.shape[0])))


@functools.partial(jax.jit, static_argnums=2)
def _closest_vertices(points, V, chunk):
    n_points = points.shape[0]
    n_chunks = -(-n_points // chunk)
    centre = jnp.mean(V, axis=0, keepdims=True)
    centred_V = V - centre
    V_squared = jnp.sum(centred_V * centred_V, axis=1)
    padded = jnp.pad(points - centre, ((0, n_chunks * chunk - n_points), (0, 0)))

    def nearest_in_chunk(block: Float[Array, "C 3"]) -> Int[Array, " C"]:
        return first_argmin(V_squared[None, :] - 2 * block @ centred_V.T)

    index = jax.lax.map(nearest_in_chunk, padded.reshape(n_chunks, chunk, 3))
    index = index.reshape(-1)[:n_points]
    return index, safe_norm(points - V[index])


def first_argmin(values: Float[Array, "N M"]) -> Int[Array, " N"]:
    """``jnp.argmin(values, axis=1)`` (the first index attaining each row's minimum), as int32.

    The row minimum, then the lowest index attaining it: two plain reductions instead of
    XLA's variadic argmin reduce, ≈ 5× faster on CPU for the rank matrices of the searches.
    """
    best = jnp.min(values, axis=1, keepdims=True)
    order = jnp.arange(values.shape[1], dtype=jnp.int32)
    return jnp.min(jnp.where(values == best, order[None, :], values.shape[1]), axis=1)


def point_to_plane_distances(
    points: Float[Array, "P 3"],
    plane_points: Float[Array, "P 3"],
    plane_normals: Float[Array, "P 3"],
) -> Float[Array, " P"]:
    """Signed distance of each point to the tangent plane through `plane_points` with normal n.

    d_k = n_k · (p_k − q_k): positive on the side the normal points to. With unit normals this
    is the tangential distance of E^sds (sec. 3.4) and n_i^s · v_i^b − d_i^s of E^dt and E^p
    (sec. 3.5, A.2). Pair the planes with the points first, e.g.
    `index, _ = closest_vertices(points, V)` and pass `V[index], N[index]`.

    Args:
        points: points [P, 3].
        plane_points: a point on each plane [P, 3].
        plane_normals: unit plane normals [P, 3].

    Returns:
        Signed distances [P], in units of the points.
    """
    return jnp.sum(plane_normals * (points - plane_points), axis=-1)


def grouped_closest_vertices(
    points: Float[Array, "P 3"],
    V: Float[Array, "N 3"],
    members: Int[Array, "G S"],
    *,
    count: int,
    fallback: float,
    chunk: int = 256,
    return_groups: bool = False,
) -> tuple[Int[Array, " P"], Float[Array, " P"]]:
    """`closest_vertices`, searched only in the vertex groups whose boxes are nearest, exact.

    The vertices are grouped (``members``: control patches of a subdivision surface in the fit,
    `vertex_groups` of a fixed surface in the pose relaxation); each group's bounding box comes
    from the current `V`, so the grouping may be reused while the vertices move. Each point
    searches the members of the ``count`` groups with the nearest boxes; the squared distance
    to the next box bounds every vertex left out, so a best candidate strictly closer than
    that is the closest vertex. Points without that proof (up to ``fallback`` of them, else
    all) are searched by brute force (`closest_vertices`). Ties between equally close vertices may
    resolve to another one than `closest_vertices`. Coordinates are handled as separate
    x/y/z columns: XLA's CPU gathers over a minor axis of 3 are several times slower.
    Jit-able; every argument after ``members`` is static.

    Args:
        points: query points [P, 3].
        V: vertex positions [N, 3].
        members: vertex indices of each group [G, S]; padding entries hold N.
        count: groups searched per point (at most G are used).
        fallback: fraction of the points the brute-force pass takes.
        chunk: points per step of the box search (memory O(chunk · (G + count · S))).
        return_groups: also return each point's searched groups and the distance to the
            nearest box left out (0 where brute force decided), for `closest_in_groups`.

    Returns:
        ``(index, distance)``: closest vertex [P] (int32) and Euclidean distance [P]; with
        ``return_groups`` also ``(groups [P, count], clearance [P])``.
    """
    boxes = _group_boxes(V, members)

    def box_search(points, count):
        count = min(count, members.shape[0])

        def search(block: Float[Array, "C 3"]):
            candidates, bound = _nearest_boxes(block, boxes, count)
            index, squared = _closest_members(block, boxes, members, candidates)
            if return_groups:
                return index, squared < bound, candidates, bound
            return index, squared < bound

        n_points = points.shape[0]
        size = max(1, min(chunk, n_points))
        n_chunks = -(-n_points // size)
        padded = jnp.pad(points, ((0, n_chunks * size - n_points), (0, 0)))
        found = jax.lax.map(search, padded.reshape(n_chunks, size, 3))
        return tuple(x.reshape(-1, *x.shape[2:])[:n_points] for x in found)

    n_points = points.shape[0]
    index, proven, *groups = box_search(points, count)
    index = redo_unproven(
        proven,
        (int(fallback * n_points),),
        lambda rows: closest_vertices(points if rows is None else points[rows], V)[0],
        index,
    )
    distance = safe_norm(points - V[index])
    if not return_groups:
        return index, distance
    candidates, bound = groups
    return index, distance, candidates, jnp.where(proven, jnp.sqrt(bound), 0.0)


def redo_unproven(proven: Bool[Array, " P"], rooms: tuple[int, ...], redo, current):
    """``current`` with the rows that ``proven`` leaves out computed again by ``redo``.

    ``redo(rows)`` returns a pytree shaped like ``current`` for the given rows (``None``: all
    rows). The rows go in the smallest of ``rooms`` that holds them all (a fixed size, so it
    jits); when none does, every row is redone. Proven rows keep their values (the padding of
    a room repeats row 0). The pattern of a search that proves most of its answers cheaply.
    """
    rooms = tuple(sorted({max(1, room) for room in rooms}))

    def some(room):
        (rows,) = jnp.nonzero(~proven, size=room, fill_value=0)
        keep = proven[rows]

        def merge(old, new):
            kept = keep.reshape(keep.shape + (1,) * (new.ndim - 1))
            return old.at[rows].set(jnp.where(kept, old[rows], new))

        return jax.tree.map(merge, current, redo(rows))

    branch = jnp.searchsorted(jnp.asarray(rooms), jnp.sum(~proven))  # the first room that fits
    branches = [functools.partial(some, room) for room in rooms] + [lambda: redo(None)]
    return jax.lax.switch(branch, branches)


def closest_in_groups(
    points: Float[Array, "P 3"],
    V: Float[Array, "N 3"],
    members: Int[Array, "G S"],
    groups: Int[Array, "P K"],
) -> tuple[Int[Array, " P"], Float[Array, " P"]]:
    """The closest vertex of each point among the members of its own ``groups`` (not proven).

    With the ``groups`` and ``clearance`` of ``grouped_closest_vertices(..., return_groups=True)``
    at earlier positions ``q`` of the points, the result is the closest vertex of all wherever
    ``distance < clearance - |points - q|`` (every vertex left out is at least that far).

    Returns:
        ``(index, distance)``: best member [P] (int32) and Euclidean distance [P].
    """
    index, squared = _closest_members(points, _group_boxes(V, members), members, groups)
    return index, jnp.sqrt(squared)


def _group_boxes(V, members):
    """Each group's box (low, high: x, y, z columns [G]) and its members' coordinates [G, S]
    (padding far away, never closest)."""
    n_vertices = V.shape[0]
    valid = members < n_vertices
    columns = [V[:, axis][jnp.minimum(members, n_vertices - 1)] for axis in range(3)]  # [G, S]
    low = [jnp.min(jnp.where(valid, c, jnp.inf), axis=1) for c in columns]
    high = [jnp.max(jnp.where(valid, c, -jnp.inf), axis=1) for c in columns]
    far = [jnp.where(valid, c, jnp.asarray(1e30, V.dtype)) for c in columns]
    return low, high, far


def _nearest_boxes(block, boxes, count):
    """The ``count`` groups with the nearest boxes [C, count] and the squared distance to the
    next box [C]."""
    low, high, _ = boxes
    point = [block[:, a, None] for a in range(3)]  # [C, 1] each
    outside = [
        jnp.maximum(jnp.maximum(low[a][None] - point[a], 0.0), point[a] - high[a][None])
        for a in range(3)
    ]
    gap = sum(d * d for d in outside)  # squared distance to each box [C, G]
    group = jnp.arange(gap.shape[1], dtype=jnp.int32)
    picks = []
    for _ in range(count):  # rounds of a row minimum: faster than float64 top_k on CPU
        pick = first_argmin(gap)
        picks.append(pick)
        gap = jnp.where(group[None] == pick[:, None], jnp.inf, gap)
    return jnp.stack(picks, axis=1), jnp.min(gap, axis=1, initial=jnp.inf)


def _closest_members(block, boxes, members, candidates):
    """The closest member of the ``candidates`` groups [C, K] of each point, and its squared
    distance."""
    far = boxes[2]
    width = members.shape[1]
    point = [block[:, a, None] for a in range(3)]
    squared = sum((far[a][candidates] - point[a][..., None]) ** 2 for a in range(3))
    squared = squared.reshape(block.shape[0], -1)  # [C, K · S]
    best = first_argmin(squared)
    rows = jnp.arange(block.shape[0])
    index = members[candidates[rows, best // width], best % width]
    return index.astype(jnp.int32), squared[rows, best]


def vertex_groups(V: Float[np.ndarray, "N 3"], *, size: int = 32) -> Int[np.ndarray, "G S"]:
    """Groups of at most ``size`` vertices for `grouped_closest_vertices` (host).

    Median splits along the longest box axis until every group is small enough: a power of two
    of groups of ⌊N / G⌋ or ⌈N / G⌉ vertices, spatially compact for a fixed surface.

    Args:
        V: vertex positions [N, 3].
        size: most vertices per group (a positive int).

    Returns:
        ``members`` [G, S] (int32), padding entries N.
    """
    V = np.asarray(V)
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise RangeError(f"size must be a positive int, got {size!r}.")
    groups = [np.arange(V.shape[0])]
    while max(g.size for g in groups) > size:
        halves = []
        for g in groups:
            order = g[np.argsort(V[g, int(np.argmax(np.ptp(V[g], axis=0)))], kind="stable")]
            halves += [order[: order.size // 2], order[order.size // 2 :]]
        groups = halves
    members = np.full((len(groups), max(g.size for g in groups)), V.shape[0], np.int32)
    for row, g in enumerate(groups):
        members[row, : g.size] = g
    return members
