"""Catmull-Clark surface fitting to supported body samples (thesis sec. 3.4, Algorithm 3.1, A.1).

The control mesh V* minimises

    E^sds = Σ_k ρ_k [(1−τ) ||v_k^b − v_k^s||² + τ ((v_k^b − v_k^s)·n_k^s)²]
            + σ Σ_j ||L(v_j*)||² + Σ_j γ_j ||v_j* − v_j^0||²

over fine vertices ``V^s = S̄ V*`` subject to the non-penetration constraints
``(v_k^s − v̂_k^b)·n̂_k^b ≥ −margin``. Algorithm 3.1 linearises it: with the closest fine
vertex v_k^s of every body sample frozen, E^sds is a quadratic in V* and the constraints are
linear (eq. 3.1); each step solves that constrained least-squares problem with the dense
interior-point solver of `ergojax.solvers`, and the loop repeats until the energy stops
improving.

Topology is static: S̄, the Laplace–Beltrami operator of the control mesh, the limit-normal
stencils and the sample set are built once on the host (`fit_problem`); the loop is one jitted
`lax.while_loop` (`solve_fit`). The weights follow the energy above (the matrix of A.1 shows
the square roots of these weights as rows of A).

Non-penetration: eq. 3.1 constrains the fine vertices matched to samples against the
tangent plane of their closest body point v̂^b. The body points are every vertex of the
supported parts, whatever its ρ (``FitProblem.body_points``): with the ρ > 0 samples alone,
a vertex beside the edge of the loaded region lies "behind" the plane of an edge sample that
faces away from it, although it is centimetres outside the body. The surface then moves, the
matches change, and a vertex that no row held (or held against another plane) can end
behind a body tangent plane. Here every fine vertex within `CONTACT_BAND` of a body carries a
row too, against the most restrictive of its `NEIGHBOUR_PLANES` nearest planes, and each
step is a backtracking line search toward the solve's solution: the longest of the steps
α₀, α₀/2, α₀/4, … down to 2^−``line_search`` whose iterate, re-matched, violates no
constraint of eq. 3.1 and has lower E^sds (α₀ = 1, or twice the last step where that was
shorter: a step that had to be halved is usually halved again at the next solve).
From a feasible initial design every iterate is then feasible and E^sds never increases; the
loop stops when E^sds settles, when no step length is acceptable, or after ``iterations``
steps. (An initial design that already penetrates takes full steps until it is feasible.)

Cost: a step never forms Ŝᵀ W Ŝ densely. Both the data term and the interior-point Newton
matrix are Gram matrices ``Σ_f (W_f ⊗ S̄_fᵀ S̄_f)`` of per-fine-vertex 3 × 3 weights, and a
fine vertex's row of S̄ only touches the 16 control vertices of its patch (more at
extraordinary vertices): `PatchStencils` sums them patch by patch (V · 16² · 9 products
instead of K · (3V)²). The interior-point iterations apply the non-penetration rows
``n̂ ⊗ S̄_f`` patch by patch too (`_constraint_operators`), not as a dense [M, 3V] matrix.
Each sample's closest fine vertex and the fine vertices' planes come from one host search
with k-d trees (`_host_search`: 10–15 ms a linearisation on the benchmark, under a third
of the fit; the samples' query, ≈ 4 ms beside the bodies', took ≈ 18 ms as the patch-box
search of `grouped_closest_vertices` in XLA). The early steps' interior-point solves stop
at a loose tolerance (`FitSettings.step_tol`: ≈ 3–7 iterations instead of ≈ 10 on the
benchmark), the later ones at ``qp_tol``; the exact solve that the derivatives in ρ and σ
need is compiled in but only runs where they are taken. Every solve
starts from its linearisation point (`inequality_qp`'s ``x_start``): the step is short near
convergence, and the start needs no factorisation (56 iterations a benchmark fit instead of
66 from Mehrotra's start).
"""

import dataclasses
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache, partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, ArrayLike, Bool, Float, Int
from scipy.spatial import cKDTree

from ergojax.errors import MeshError, RangeError, ShapeError
from ergojax.fit.targets import FitTarget, check_targets, stack_samples
from ergojax.mesh import cotangent_laplacian, vertex_areas, vertex_normals
from ergojax.solvers import ConstrainedLSQResult, QPStatus, inequality_qp
from ergojax.subdiv import SparseOperator, catmull_clark_matrix, limit_matrices, limit_normals

#: A sample lies on the wrong side of its body tangent plane when it does so by more than this.
PENETRATION_TOLERANCE = 1e-4  # metres
#: Fine vertices this close to a body carry a non-penetration row even when no sample is
#: matched to them yet (so a surface cannot fold into the body between matched vertices).
CONTACT_BAND = 0.1  # metres
#: A row holds the fine vertex in front of the tangent planes of this many nearest samples:
#: after the step moves it, its new nearest sample is most likely one of them, so the
#: re-associated constraint of eq. 3.1 still holds (one plane leaves mm-deep violations in
#: the creases of a body, where neighbouring sample planes disagree).
NEIGHBOUR_PLANES = 4
#: The host search's second thread: the samples' query runs beside the body queries (cKDTree
#: releases the GIL), while XLA waits for the callback.
_SEARCH_THREAD = ThreadPoolExecutor(1, thread_name_prefix="ergojax-fit-search")


class PatchStencils(eqx.Module):
    """S̄ grouped by control quad, for Gram matrices ``Σ_f W_f ⊗ S̄_fᵀ S̄_f`` patch by patch.

    Every fine vertex is assigned to one control quad whose subdivided patch contains it. The
    rows of S̄ of a patch's fine vertices only touch the control vertices of the patch's
    support (16 for a regular quad), so a Gram matrix over the fine mesh is a batch of small
    products, scattered into the [3V, 3V] matrix (`stencil_gram`).

    Attributes:
        members: the fine vertices of each patch [P, F], padded with VV (a zero weight).
        columns: the control vertices of each patch's support [P, L], padded with 0.
        stencils: ``S̄[members][:, columns]`` of each patch, transposed [P, L, F], zero in
            the padding (in this layout `stencil_gram`'s product is XLA's plain batched GEMM;
            contracting the middle axis of [P, F, L] costs a copy: 1.7 vs 0.9 ms).
        gram_slots: where `stencil_gram` adds each patch's upper blocks in the flattened
            [3V, 3V] matrix [P · L · 6 · L] (one flat scatter is ≈ 2× faster than indexing
            rows and columns).
    """

    members: Int[Array, "P F"]
    columns: Int[Array, "P L"]
    stencils: Float[Array, "P L F"]
    gram_slots: Int[Array, " PL6L"]

    @classmethod
    def from_subdivision(
        cls, S: sp.csr_matrix, fine_quads: np.ndarray, n_quads: int, dtype
    ) -> "PatchStencils":
        """Groups the rows of S̄ by the control quad whose children hold the fine vertex.

        Relies on `catmull_clark_matrix`'s order: each control quad's child quads are
        consecutive, the same number for every quad.
        """
        S = sp.csr_matrix(S)
        children = fine_quads.reshape(n_quads, -1)
        # A vertex on a patch border goes to the patch of its owners with the fewest
        # members so far: the padded width F (the cost of every Gram matrix) stays near the
        # mean instead of the full patch of the first owner.
        patches_of = [[] for _ in range(S.shape[0])]
        for p, patch in enumerate(children):
            for v in np.unique(patch):
                patches_of[v].append(p)
        sizes = np.zeros(n_quads, np.int64)
        owner = np.empty(S.shape[0], np.int64)
        for v in sorted(range(S.shape[0]), key=lambda v: len(patches_of[v])):
            owner[v] = min(patches_of[v], key=lambda p: sizes[p])
            sizes[owner[v]] += 1
        members = [np.flatnonzero(owner == p) for p in range(n_quads)]
        columns = [np.unique(S[m].indices) for m in members]
        F, L = max(map(len, members)), max(map(len, columns))
        member_array = np.full((n_quads, F), S.shape[0])
        column_array = np.zeros((n_quads, L), np.int64)
        stencils = np.zeros((n_quads, L, F))
        for p, (m, c) in enumerate(zip(members, columns, strict=True)):
            member_array[p, : m.size] = m
            column_array[p, : c.size] = c
            stencils[p, : c.size, : m.size] = S[m][:, c].toarray().T
        n = S.shape[1]
        offsets = np.stack(np.triu_indices(3)) * n  # the blocks (a, b), a ≤ b
        rows = column_array[:, :, None, None] + offsets[0][None, None, :, None]
        cols = column_array[:, None, None, :] + offsets[1][None, None, :, None]
        return cls(
            jnp.asarray(member_array, jnp.int32),
            jnp.asarray(column_array, jnp.int32),
            jnp.asarray(stencils, dtype),
            jnp.asarray((rows * 3 * n + cols).reshape(-1), jnp.int32),
        )


def stencil_gram(
    patches: PatchStencils,
    weights: Float[Array, "VV 3 3"],
    n_control: int,
    *,
    add_to: Float[Array, "n n"] | None = None,
) -> Float[Array, "n n"]:
    """``Σ_f W_f ⊗ S̄_fᵀ S̄_f`` as a [3V, 3V] matrix in the x-, y-, z-block order of A.1.

    Entry ``(a·V + i, b·V + j)`` is ``Σ_f W_f[a, b] S̄[f, i] S̄[f, j]``: the data term of E^sds
    (``W_f`` the ρ-weighted blend of the samples matched to f) and ``Gᵀ diag(d) G`` of the
    non-penetration rows ``n̂ ⊗ S̄_f`` (``W_f = Σ d n̂ n̂ᵀ``) alike. ``W_f`` must be symmetric.
    With ``add_to`` (a [3V, 3V] matrix) only the blocks a ≤ b are assembled, added into a
    copy of it: the upper triangle `inequality_qp`'s Cholesky factorisation reads, without the
    transpose and sum of the full matrix, and without a matrix of zeros and a sum with P.
    """
    padded = jnp.concatenate([weights, jnp.zeros((1, 3, 3), weights.dtype)])[patches.members]
    B = patches.stencils  # [P, L, F]
    n_patches, _, width = B.shape
    # The Gram matrix is symmetric: the blocks (a, b) with a ≤ b are computed, as one batched
    # product per patch; the full matrix adds their transpose (with the diagonal blocks
    # halved).
    full = add_to is None
    first, second = np.triu_indices(3)
    scale = np.where((first == second) & full, 0.5, 1.0)
    weighted = (padded[:, :, first, second] * scale[None, None, :])[..., None]  # [P, F, 6, 1]
    right = weighted * jnp.swapaxes(B, 1, 2)[:, :, None, :]
    right = jax.lax.optimization_barrier(right.reshape(n_patches, width, -1))
    local = B @ right  # [P, L, 6 L]
    n = 3 * n_control
    base = jnp.zeros(n * n, weights.dtype) if full else add_to.reshape(-1)
    upper = base.at[patches.gram_slots].add(local.reshape(-1)).reshape(n, n)
    return upper + upper.T if full else upper


class FitProblem(eqx.Module):
    """Everything about a fit that is fixed before the loop starts (host-built, jit argument).

    Attributes:
        subdivision: S̄ as a dense matrix [VV, V] (``V^s = S̄ V*``, A.1).
        patches: S̄ grouped by control quad (`PatchStencils`), for the Gram matrices.
        fine_quads: quads of the subdivided mesh [QQ, 4].
        laplacian: the cotangent Laplace–Beltrami operator M⁻¹L of the initial control mesh
            [V, V] (the smoothing term of E^sds).
        limit_tangents: limit tangent stencils composed with S̄ (for the limit normals).
        initial: the initial control vertices V⁰ [V, 3].
        free: 1 for control vertices the solver moves, 0 for hard-fixed ones [V].
        gamma: soft-constraint weights γ_j [V].
        samples: body sample points v^b of every target [K, 3].
        importance: their importance ρ [K].
        tau_max: the final blend τ_max between point-to-point and tangential distance.
        margin: soft-body margin the surface may sink into the body (sec. 3.8.1), metres.
        owner: the target each sample belongs to [K].
        body_points: the surface of the supported parts of every target [B, 3]: all their
            vertices, whatever their ρ — the points v̂^b of the non-penetration planes.
        body_normals: their outward normals n̂^b [B, 3].
        body_owner: the target each of them belongs to [B].
    """

    subdivision: Float[Array, "VV V"]
    patches: PatchStencils
    fine_quads: Int[Array, "QQ 4"]
    laplacian: Float[Array, "V V"]
    limit_tangents: tuple[SparseOperator, SparseOperator]
    initial: Float[Array, "V 3"]
    free: Float[Array, " V"]
    gamma: Float[Array, " V"]
    samples: Float[Array, "K 3"]
    importance: Float[Array, " K"]
    tau_max: Float[Array, ""]
    margin: Float[Array, ""]
    owner: Int[Array, " K"]
    body_points: Float[Array, "B 3"]
    body_normals: Float[Array, "B 3"]
    body_owner: Int[Array, " B"]


class FitSettings(eqx.Module):
    """Loop settings (static: changing one recompiles).

    Attributes:
        iterations: most linearise-and-solve steps of Algorithm 3.1.
        tau_steps: τ rises linearly from 0 to τ_max over this many steps.
        rtol: the loop stops when a step lowers E^sds by less than this fraction.
        damping: proximal weight toward the current iterate, relative to the mean diagonal of
            the data term; keeps directions that nothing else fixes (e.g. τ = 1 and σ = 0).
        qp_tol: tolerance of the loop's exact solves (see ``step_tol``).
        step_tol: tolerance of the loop's interior-point solves until a step lowers E^sds
            by less than ``loose_until``; from then on they use ``qp_tol``, and only such
            solves end the loop by settling. An early step need not be exact (the line
            search and the next linearisation absorb its error, and every iterate is
            checked against eq. 3.1), but a loose solve stops inside the feasible set, off
            its active constraints, so loose steps alone approach a contact slowly.
        loose_until: see ``step_tol`` (a relative decrease of E^sds).
        derivative_tol: tolerance of `final_solve`, the last accepted step solved again for
            the derivatives `solve_fit` returns (only computed where they are taken). Tighter
            than ``qp_tol``: at 1e-8 weakly active rows still sit at z ≈ s, where the
            returned point is far from the solution (derivatives were measured 3× off).
        qp_iterations: most interior-point iterations per solve.
        line_search: the line search halves a step that would penetrate or raise E^sds
            down to 2^−line_search of the solve's step; a step still unacceptable then ends
            the loop.
    """

    iterations: int = eqx.field(static=True, default=10)
    tau_steps: int = eqx.field(static=True, default=4)
    rtol: float = eqx.field(static=True, default=1e-4)
    damping: float = eqx.field(static=True, default=1e-8)
    qp_tol: float = eqx.field(static=True, default=1e-8)
    step_tol: float = eqx.field(static=True, default=1e-3)
    loose_until: float = eqx.field(static=True, default=2e-2)
    derivative_tol: float = eqx.field(static=True, default=1e-10)
    qp_iterations: int = eqx.field(static=True, default=60)
    line_search: int = eqx.field(static=True, default=4)


class Linearisation(eqx.Module):
    """Correspondences frozen for one step (Algorithm 3.1, steps 2–3).

    A non-penetration row ``(v_f − v̂^b)·n̂^b ≥ −margin`` belongs to a fine vertex f: v̂^b is
    the sample closest to f of a body f is matched to (f is some v_k^s of that body, the rows
    of eq. 3.1) or lies within `CONTACT_BAND` of; of several such bodies, the one whose plane
    f is deepest behind (``clearance``). The row itself uses the most restrictive plane of
    the `NEIGHBOUR_PLANES` nearest samples (``slack``). Each step keeps the K rows of least
    slack.
    """

    closest: Int[Array, " K"]  # fine vertex v_k^s closest to sample k
    surface_normals: Float[Array, "K 3"]  # n_k^s
    clearance: Float[Array, " VV"]  # eq. 3.1's constraint value per fine vertex; +inf: none
    slack: Float[Array, " VV"]  # row value of every fine vertex; +inf: no row
    rows: Int[Array, " M"]  # the fine vertices of the kept rows
    plane_points: Float[Array, "M 3"]  # v̂^b of each kept row
    plane_normals: Float[Array, "M 3"]  # n̂^b of each kept row
    active: Bool[Array, " M"]  # kept rows that are candidates (the rest are padding)


class FitTrace(eqx.Module):
    """What `solve_fit` returns: the control vertices and the loop's record.

    Attributes:
        control_vertices: the fitted control mesh V* [V, 3] (differentiable in ρ and σ).
        energy: E^sds of the accepted iterates [iterations + 1]; NaN after ``accepted``.
        accepted: number of accepted steps.
        qp_status: `QPStatus` of each step's solve [iterations]; −1 for steps not taken.
        closest: each sample's closest fine vertex at ``control_vertices`` [K].
        penetrating: samples on the wrong side of their body tangent plane at the end.
        max_penetration: the deepest such violation, metres.
        linearised_at: the iterate whose linearisation gave ``control_vertices`` [V, 3].
        linearisation: that linearisation (correspondences, normals, planes).
        tau: the τ of that last accepted solve.
        step_length: the fraction of that solve's step that was taken (line search).
    """

    control_vertices: Float[Array, "V 3"]
    energy: Float[Array, " I"]
    accepted: Int[Array, ""]
    qp_status: Int[Array, " I"]
    closest: Int[Array, " K"]
    penetrating: Int[Array, ""]
    max_penetration: Float[Array, ""]
    linearised_at: Float[Array, "V 3"]
    linearisation: Linearisation
    tau: Float[Array, ""]
    step_length: Float[Array, ""]


class FitResult(eqx.Module):
    """A fitted design (Algorithm 3.1).

    Attributes:
        control_vertices: the optimal control mesh V* [V, 3].
        quads: its quads [Q, 4].
        fine_vertices: the subdivided surface V^s = S̄ V* [VV, 3].
        fine_quads: its quads [QQ, 4].
        limit_normals: unit limit-surface normals at the fine vertices [VV, 3].
        energy: E^sds of the initial design and after each accepted step [n + 1]. Entry i
            is E^sds at iterate i, its closest fine vertices v_k^s and normals n_k^s found
            anew (Algorithm 3.1, steps 2–3), with the τ of step i (τ rises over the first
            ``tau_steps`` steps; E^sds does not increase with τ at a fixed design). Every
            accepted step lowers it, so the sequence never increases (from a feasible
            initial design; see the module note).
        distances: distance from each sample to its closest fine vertex [K], metres.
        mean_distance: ρ-weighted mean of ``distances``.
        max_distance: largest of ``distances``.
        penetrating_samples: samples k whose closest fine vertex v_k^s lies behind the
            tangent plane of its own closest body point v̂^b (of the supported parts) by more
            than ``margin`` + `PENETRATION_TOLERANCE` — eq. 3.1's constraints, evaluated
            with the final design's correspondences; samples sharing a fine vertex count once.
        max_penetration: the deepest such violation beyond the margin, metres.
        qp_status: `QPStatus` of each solve.
        status: the status of the last solve (``QPStatus.SOLVED`` when all went well).
    """

    control_vertices: Float[Array, "V 3"]
    quads: Int[Array, "Q 4"]
    fine_vertices: Float[Array, "VV 3"]
    fine_quads: Int[Array, "QQ 4"]
    limit_normals: Float[Array, "VV 3"]
    energy: Float[Array, " n"]
    distances: Float[Array, " K"]
    mean_distance: Float[Array, ""]
    max_distance: Float[Array, ""]
    penetrating_samples: int
    max_penetration: float
    qp_status: Int[Array, " n"]
    status: int


def fit_problem(
    control_V: Float[ArrayLike, "V 3"],
    quads: Int[ArrayLike, "Q 4"],
    targets: FitTarget | Sequence[FitTarget],
    *,
    levels: int = 3,
    tau_max: float = 0.5,
    gamma: float | Float[ArrayLike, " V"] = 0.0,
    fixed: Int[ArrayLike, " n"] | Bool[ArrayLike, " V"] | None = None,
    margin: float = 0.0,
    min_importance: float = 0.0,
    rest_V: Float[ArrayLike, "V 3"] | None = None,
) -> FitProblem:
    """Builds the static part of a fit on the host and validates every input.

    Args:
        control_V: initial control vertices V⁰ [V, 3], metres.
        quads: control quads [Q, 4], counter-clockwise seen from the bodies.
        targets: one `FitTarget` or a scenario of several.
        levels: subdivision level s of the fitted surface.
        tau_max: final weight τ_max ∈ [0, 1] of the tangential distance.
        gamma: soft-constraint weight γ_j ≥ 0 pulling control vertices to V⁰ (scalar or [V]).
        fixed: hard-fixed control vertices, as indices or a boolean mask [V].
        margin: soft-body margin ≥ 0 (sec. 3.8.1, about 0.03 m), metres.
        min_importance: samples need ρ above this to take part.
        rest_V: the design [V, 3] whose cotangent Laplace–Beltrami operator (weights and
            vertex areas) L is in the smoothing term σ Σ_j ||L(v_j*)||²; default ``control_V``.
            When a fitted design is fitted again (an interactive session), pass the design the
            edits started from: a fitted mesh can have near-degenerate quads, whose operator
            is huge and makes the solves fail, and each refit would smooth differently.

    Returns:
        A `FitProblem`.

    Raises:
        ShapeError: wrong shapes or dtypes (non-quad faces included), or JAX without x64.
        MeshError: NaN control vertices or samples, a broken control mesh, or a body that lies
            entirely behind the initial surface (flip the quads or move the body).
        RangeError: settings out of range, an empty support mask, nothing to fit.
    """
    control_V = np.asarray(control_V)
    quads = np.asarray(quads)
    if control_V.ndim != 2 or control_V.shape[1] != 3 or control_V.dtype.kind != "f":
        raise ShapeError(
            f"control_V must be float [V, 3], got {control_V.dtype} {control_V.shape}."
        )
    if quads.ndim != 2 or quads.shape[1] != 4 or quads.dtype.kind not in "iu":
        raise ShapeError(
            f"quads must be integer [Q, 4] (a quad control mesh), got {quads.dtype} "
            f"{quads.shape}; split other polygons with one Catmull-Clark step first."
        )
    if not np.isfinite(control_V).all():
        raise MeshError("control_V holds NaN or infinity; fix the initial design.")
    dtype = jnp.asarray(control_V).dtype
    if dtype != jnp.float64:
        raise ShapeError(
            f"the fit needs float64, but JAX computes in {dtype}: its interior-point solves "
            "cannot reach their tolerance there (they stop with NUMERICAL_ERROR). Call "
            "jax.config.update('jax_enable_x64', True) at the start of your script (the CLI does)."
        )
    if not 0 <= tau_max <= 1:
        raise RangeError(f"tau_max must lie in [0, 1], got {tau_max!r}.")
    if not (np.isfinite(margin) and margin >= 0):
        raise RangeError(f"margin must be finite and >= 0 metres, got {margin!r}.")
    n = control_V.shape[0]
    gamma = np.broadcast_to(np.asarray(gamma, dtype=np.float64), (n,)).copy()
    if not np.isfinite(gamma).all() or (gamma < 0).any():
        raise RangeError("gamma must be finite and >= 0 (one value or one per control vertex).")
    free = np.ones(n)
    if fixed is not None:
        fixed = np.asarray(fixed)
        if fixed.dtype == np.bool_:
            if fixed.shape != (n,):
                raise ShapeError(f"a fixed mask must have shape [{n}], got {fixed.shape}.")
            fixed = np.flatnonzero(fixed)
        if fixed.size and (fixed.min() < 0 or fixed.max() >= n):
            raise RangeError(
                f"fixed indices must lie in [0, {n}); got {fixed.min()}..{fixed.max()}."
            )
        free[fixed] = 0.0
    if not free.any():
        raise RangeError("every control vertex is fixed; nothing to fit.")
    scenario = check_targets(targets)
    samples, _, importance, owner = stack_samples(scenario, min_importance)
    body_points, body_normals, _, body_owner = stack_samples(scenario, None)

    S, fine_quads = catmull_clark_matrix(quads, n, levels)
    _, tangent1, tangent2 = limit_matrices(fine_quads, S.shape[0])
    V0 = jnp.asarray(control_V, dtype)
    rest = V0 if rest_V is None else jnp.asarray(_check_rest(rest_V, control_V.shape), dtype)
    C = cotangent_laplacian(rest, jnp.asarray(quads))
    areas = np.asarray(vertex_areas(rest, jnp.asarray(quads)))
    if (areas <= 0).any():
        raise MeshError(
            "the control mesh (rest_V where given) has a vertex with zero area; remove "
            "degenerate quads."
        )
    laplacian = C.toarray() / areas[:, None]
    fine_V = S @ control_V
    _check_sides(fine_V, np.asarray(vertex_normals(jnp.asarray(fine_V), fine_quads)), scenario)
    return FitProblem(
        subdivision=jnp.asarray(S.toarray(), dtype),
        patches=PatchStencils.from_subdivision(S, fine_quads, quads.shape[0], dtype),
        fine_quads=jnp.asarray(fine_quads, jnp.int32),
        laplacian=jnp.asarray(laplacian, dtype),
        limit_tangents=(
            SparseOperator.from_scipy(tangent1 @ S, dtype=dtype),
            SparseOperator.from_scipy(tangent2 @ S, dtype=dtype),
        ),
        initial=V0,
        free=jnp.asarray(free, dtype),
        gamma=jnp.asarray(gamma, dtype),
        samples=samples.astype(dtype),
        importance=importance.astype(dtype),
        tau_max=jnp.asarray(tau_max, dtype),
        margin=jnp.asarray(margin, dtype),
        owner=owner,
        body_points=body_points.astype(dtype),
        body_normals=body_normals.astype(dtype),
        body_owner=body_owner,
    )


def _check_rest(rest_V, shape) -> np.ndarray:
    rest_V = np.asarray(rest_V)
    if rest_V.shape != shape or rest_V.dtype.kind != "f":
        raise ShapeError(f"rest_V must be float {list(shape)} like control_V, got {rest_V.shape}.")
    if not np.isfinite(rest_V).all():
        raise MeshError("rest_V holds NaN or infinity.")
    return rest_V


def _check_sides(fine_V: np.ndarray, fine_N: np.ndarray, scenario) -> None:
    """Raises MeshError when a body lies entirely behind the initial surface."""
    for t, target in enumerate(scenario):
        points = np.asarray(target.vertices)[np.asarray(target.support)]
        _, index = cKDTree(fine_V).query(points)
        side = np.sum((points - fine_V[index]) * fine_N[index], axis=1)
        if (side < 0).all():
            raise MeshError(
                f"target {t} lies entirely behind the initial surface (against its normals); "
                "flip the quads' winding or move the body to the front side."
            )


def fit_surface(
    control_V: Float[ArrayLike, "V 3"],
    quads: Int[ArrayLike, "Q 4"],
    targets: FitTarget | Sequence[FitTarget],
    *,
    levels: int = 3,
    sigma: float = 1e-4,
    tau_max: float = 0.5,
    gamma: float | Float[ArrayLike, " V"] = 0.0,
    fixed: Int[ArrayLike, " n"] | Bool[ArrayLike, " V"] | None = None,
    iterations: int = 10,
    margin: float = 0.0,
    min_importance: float = 0.0,
    rest_V: Float[ArrayLike, "V 3"] | None = None,
    settings: FitSettings | None = None,
) -> FitResult:
    """Fits a Catmull-Clark surface to posed bodies (Algorithm 3.1, eq. 3.1 and A.1).

    Each step subdivides with S̄, finds every sample's closest fine vertex, and solves the
    linearised constrained least-squares problem of eq. 3.1 — point-to-point distance weighted
    (1−τ)ρ, tangential distance weighted τρ with τ rising 0 → τ_max, σ times the cotangent
    Laplace–Beltrami smoothness, γ_j pulls to V⁰, hard-fixed vertices, and the
    non-penetration constraints (v_k^s − v̂_k^b)·n̂_k^b ≥ −margin. It stops when E^sds stops
    improving. For derivatives in ρ and σ, use `fit_problem` and `solve_fit` directly.

    Args:
        control_V: initial control vertices V⁰ [V, 3], metres.
        quads: control quads [Q, 4], counter-clockwise seen from the bodies.
        targets: one `FitTarget` or a scenario of several (sec. 3.6).
        levels: subdivision level s of the fitted surface.
        sigma: smoothing weight σ ≥ 0 (Fig. 3.7), units of m⁴ per unit of ρ.
        tau_max: final weight τ_max ∈ [0, 1] of the tangential distance.
        gamma: soft-constraint weights γ_j ≥ 0 (scalar or [V]).
        fixed: hard-fixed control vertices, indices or boolean mask [V].
        iterations: most steps of Algorithm 3.1.
        margin: soft-body margin (sec. 3.8.1; about 0.03 m), metres.
        min_importance: samples need ρ above this to take part.
        rest_V: the design whose cotangent Laplacian is the smoothing operator (`fit_problem`).
        settings: further loop settings (`FitSettings`); ``iterations`` overrides its own.

    Returns:
        A `FitResult`.

    Raises:
        ShapeError, MeshError, RangeError: see `fit_problem`; RangeError for a negative σ
            or ``iterations < 1``.
    """
    if not np.isfinite(sigma) or sigma < 0:
        raise RangeError(f"sigma must be finite and >= 0, got {sigma!r}.")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise RangeError(f"iterations must be an int >= 1, got {iterations!r}.")
    base = settings or FitSettings()
    settings = dataclasses.replace(base, iterations=iterations)
    problem = fit_problem(
        control_V,
        quads,
        targets,
        levels=levels,
        tau_max=tau_max,
        gamma=gamma,
        fixed=fixed,
        margin=margin,
        min_importance=min_importance,
        rest_V=rest_V,
    )
    sigma = jnp.asarray(sigma, problem.initial.dtype)
    trace = solve_fit(problem, problem.importance, sigma, settings)
    fine, normals, distances = _surface(problem, trace.control_vertices, trace.closest)
    accepted = int(trace.accepted)
    statuses = np.asarray(trace.qp_status)[: max(accepted, 1)]
    weights = np.asarray(problem.importance)
    return FitResult(
        control_vertices=trace.control_vertices,
        quads=jnp.asarray(np.asarray(quads)),
        fine_vertices=fine,
        fine_quads=problem.fine_quads,
        limit_normals=normals,
        energy=trace.energy[: accepted + 1],
        distances=distances,
        mean_distance=jnp.asarray(np.sum(weights * np.asarray(distances)) / np.sum(weights)),
        max_distance=jnp.max(distances),
        penetrating_samples=int(trace.penetrating),
        max_penetration=float(trace.max_penetration),
        qp_status=jnp.asarray(statuses),
        status=int(statuses[-1]),
    )


@jax.jit
def _surface(problem: FitProblem, control_vertices, closest):
    # ``closest`` comes from the trace (the search is compiled once, in `solve_fit`).
    fine = problem.subdivision @ control_vertices
    normals = limit_normals(control_vertices, *problem.limit_tangents)
    distances = jnp.linalg.norm(problem.samples - fine[closest], axis=1)
    return fine, normals, distances


@partial(jax.jit, static_argnames="settings")
def solve_fit(
    problem: FitProblem,
    importance: Float[Array, " K"],
    sigma: Float[Array, ""],
    settings: FitSettings | None = None,
) -> FitTrace:
    """Runs Algorithm 3.1 on a prepared problem; jitted, differentiable in ρ and σ.

    The loop itself runs on stopped gradients; the returned control vertices are its last
    accepted iterate, and their derivatives are those of that step's constrained
    least-squares problem solved again to ``derivative_tol`` with live ρ and σ
    (`final_solve`), by implicit differentiation of its KKT conditions (the correspondences
    are piecewise constant and carry no derivative). The two agree to the tolerance of that
    step's solve in the loop.

    Args:
        problem: from `fit_problem`.
        importance: ρ of the samples [K] (``problem.importance`` or a perturbation of it).
        sigma: smoothing weight σ.
        settings: a `FitSettings` (static); default `FitSettings()`.

    Returns:
        A `FitTrace`.
    """
    settings = settings or FitSettings()
    n_iter = settings.iterations
    rho_fixed, sigma_fixed = jax.lax.stop_gradient((importance, sigma))
    X0 = problem.initial

    def tau(step):
        ramp = jnp.minimum(step, settings.tau_steps) / settings.tau_steps
        return problem.tau_max * ramp.astype(X0.dtype)

    lin0 = linearise(problem, X0)
    energy0 = _energy(problem, X0, lin0, tau(0), rho_fixed, sigma_fixed)
    violation0 = _violation(lin0)
    carry0 = dict(
        X=X0,
        lin=lin0,
        energy=energy0,
        violation=violation0,
        base_X=X0,
        base_lin=lin0,
        base_tau=tau(0),
        base_alpha=jnp.ones((), X0.dtype),
        step=jnp.zeros((), jnp.int32),
        exact=jnp.zeros((), bool),  # whether the solves use qp_tol (else step_tol)
        accepted=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        history=jnp.full((n_iter + 1,), jnp.nan, X0.dtype).at[0].set(energy0),
        qp_status=jnp.full((n_iter,), -1, jnp.int32),
    )

    def trial(X, direction, alpha, tau_next):
        X_trial = X + alpha * direction
        lin = linearise(problem, X_trial)
        energy = _energy(problem, X_trial, lin, tau_next, rho_fixed, sigma_fixed)
        return dict(
            X=X_trial,
            lin=lin,
            energy=energy,
            violation=_violation(lin),
            alpha=alpha,
            tried=jnp.ones((), bool),
        )

    def body(carry):
        step = carry["step"] + 1
        tau_next = tau(step)
        solution = _step(
            problem,
            carry["X"],
            carry["lin"],
            tau_next,
            rho_fixed,
            sigma_fixed,
            settings,
            tol=jnp.where(carry["exact"], settings.qp_tol, settings.step_tol),
        )
        status = solution.status
        direction = _control(solution.x, X0.shape[0]) - carry["X"]
        energy_old = _energy(problem, carry["X"], carry["lin"], tau_next, rho_fixed, sigma_fixed)
        feasible = carry["violation"] <= PENETRATION_TOLERANCE

        def acceptable(t):
            # From a feasible iterate: a feasible one of lower E^sds. The solve keeps the
            # rows of this linearisation, but its matches and planes change with the step;
            # a shorter step changes them less (the iterate itself is feasible). From an
            # infeasible start (a penetrating initial design) the full step repairs.
            descent = (t["violation"] <= PENETRATION_TOLERANCE) & (t["energy"] < energy_old)
            return descent | ~feasible

        def search(t):
            unacceptable = ~acceptable(t) & (t["alpha"] > 0.5**settings.line_search)
            return (status == QPStatus.SOLVED) & (~t["tried"] | unacceptable)

        # The first round tries α₀ (one traced linearisation serves all rounds, which keeps
        # compilation short); the placeholder holds the shapes until then.
        untried = dict(
            X=carry["X"],
            lin=carry["lin"],
            energy=carry["energy"],
            violation=carry["violation"],
            alpha=jnp.minimum(2.0, 4.0 * carry["base_alpha"]),
            tried=jnp.zeros((), bool),
        )
        found = jax.lax.while_loop(
            search,
            lambda t: trial(carry["X"], direction, 0.5 * t["alpha"], tau_next),
            untried,
        )
        accept = (status == QPStatus.SOLVED) & acceptable(found)
        decrease = (energy_old - found["energy"]) / jnp.abs(energy_old)
        small = decrease <= settings.rtol
        # While τ still rises the energy keeps changing its meaning: do not stop early then.
        settled = (
            small & (step >= settings.tau_steps) & (found["violation"] <= PENETRATION_TOLERANCE)
        )
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(accept, a, b), new, old)  # noqa: E731
        return dict(
            X=keep(found["X"], carry["X"]),
            lin=keep(found["lin"], carry["lin"]),
            energy=keep(found["energy"], carry["energy"]),
            violation=keep(found["violation"], carry["violation"]),
            base_X=keep(carry["X"], carry["base_X"]),
            base_lin=keep(carry["lin"], carry["base_lin"]),
            base_tau=keep(tau_next, carry["base_tau"]),
            base_alpha=keep(found["alpha"], carry["base_alpha"]),
            step=step,
            exact=carry["exact"] | (decrease <= settings.loose_until),
            accepted=carry["accepted"] + accept.astype(jnp.int32),
            done=~accept | (settled & carry["exact"]) | (step >= n_iter),
            history=carry["history"]
            .at[carry["accepted"] + 1]
            .set(jnp.where(accept, found["energy"], jnp.nan)),
            qp_status=carry["qp_status"].at[step - 1].set(status),
        )

    final = jax.lax.while_loop(lambda c: ~c["done"], body, carry0)
    # Samples whose fine vertex lies behind a body tangent plane (eq. 3.1's rows), counted
    # once per fine vertex, at the final iterate's own correspondences.
    final_lin = final["lin"]
    c = final_lin.clearance[final_lin.closest]
    order = jnp.argsort(final_lin.closest, stable=True)
    key = final_lin.closest[order]
    first = jnp.concatenate([jnp.ones((1,), bool), key[1:] != key[:-1]])
    representative = jnp.zeros_like(first).at[order].set(first)
    penetrating = representative & (c < -PENETRATION_TOLERANCE)
    trace = FitTrace(
        control_vertices=final["X"],
        energy=final["history"],
        accepted=final["accepted"],
        qp_status=final["qp_status"],
        closest=final_lin.closest,
        penetrating=jnp.sum(penetrating).astype(jnp.int32),
        max_penetration=jnp.maximum(0.0, -jnp.min(c)),
        linearised_at=final["base_X"],
        linearisation=final["base_lin"],
        tau=final["base_tau"],
        step_length=final["base_alpha"],
    )
    # The accepted step solved to derivative_tol with live ρ and σ (`final_solve`): the returned
    # vertices carry its derivative, their value stays the iterate the loop checked, so
    # without derivatives this solve is dead code (XLA removes it).
    exact = final_solve(problem, trace, importance, sigma, settings)
    X = jnp.where(final["accepted"] > 0, _value_and_derivative(final["X"], exact), X0)
    return eqx.tree_at(lambda t: t.control_vertices, trace, X)


def final_solve(
    problem: FitProblem,
    trace: FitTrace,
    importance: Float[Array, " K"],
    sigma: Float[Array, ""],
    settings: FitSettings | None = None,
) -> Float[Array, "V 3"]:
    """The last accepted step of `solve_fit` redone for other ρ and σ, its linearisation frozen.

    The constrained least-squares solve of eq. 3.1 at ``trace.linearised_at`` with
    ``trace.linearisation`` and ``trace.tau``, of which the fraction ``trace.step_length`` is
    taken. `solve_fit` ends with this computation, and its derivatives in ρ and σ are the
    derivatives `solve_fit` returns. They hold the correspondences, the surface normals n^s,
    the proximal anchor and the step length fixed, so they differ from the derivative of the
    whole iteration by the (small, at convergence) change of those with the design.

    Returns:
        The control vertices [V, 3].
    """
    X = trace.linearised_at
    settings = settings or FitSettings()
    solution = _step(
        problem,
        X,
        trace.linearisation,
        trace.tau,
        importance,
        sigma,
        settings,
        tol=settings.derivative_tol,
    )
    return X + trace.step_length * (_control(solution.x, X.shape[0]) - X)


@jax.custom_jvp
def _value_and_derivative(value, differentiable):
    """Returns ``value``; its derivative is that of ``differentiable`` (a nearby exact solve)."""
    del differentiable
    return value


@_value_and_derivative.defjvp
def _value_and_derivative_jvp(primals, tangents):
    return primals[0], tangents[1]


def _control(x: Float[Array, " n"], n_control: int) -> Float[Array, "V 3"]:
    """Control vertices from the x-, y-, z-block vector of A.1."""
    return x.reshape(3, n_control).T


def linearise(problem: FitProblem, X: Float[Array, "V 3"]) -> Linearisation:
    """Algorithm 3.1, steps 2–3: subdivide, and freeze the correspondences and planes.

    Args:
        problem: from `fit_problem`.
        X: control vertices [V, 3].

    Returns:
        The `Linearisation` at ``X``: each sample's closest fine vertex and its normal, and the
        non-penetration rows — for every body and fine vertex the tangent plane of the body's
        sample closest to it, kept where the vertex is matched to a sample of that body or lies
        within `CONTACT_BAND` of it, then the K rows of least slack.
    """
    fine = _stencil_times(problem.patches, X, problem.subdivision.shape[0])
    fine_normals = vertex_normals(fine, problem.fine_quads)
    closest, nearest, plane, rows = _host_search(problem, fine)

    def value(sample):
        offset = fine - problem.body_points[sample]
        side = jnp.sum(offset * problem.body_normals[sample], axis=1) + problem.margin
        return jnp.where(sample >= 0, side, jnp.inf)

    slack = value(plane)
    return Linearisation(
        closest=closest,
        surface_normals=fine_normals[closest],
        clearance=value(nearest),
        slack=slack,
        rows=rows,
        plane_points=problem.body_points[plane[rows]],
        plane_normals=problem.body_normals[plane[rows]],
        active=jnp.isfinite(slack[rows]),
    )


def _host_search(problem: FitProblem, fine) -> tuple[Int[Array, "..."], ...]:
    """Each sample's closest fine vertex, and the body points constraining each fine vertex.

    One host search (`jax.pure_callback`) with k-d trees. The closest fine vertex of every
    sample (Algorithm 3.1, step 2) comes from a tree over the fine vertices, built anew each
    call (sliding-midpoint splits: 0.6 ms instead of 1.4 ms for median splits, and no
    slow build on the coplanar grid of a flat initial design; leaves of 64 points: the
    samples lie centimetres off the surface, and their queries took ≈ 25 % longer with 16).
    The planes come from one tree per body over its supported surface
    (``problem.body_points``), for the bodies the vertex
    is matched to or lies within `CONTACT_BAND` of (−1: none): the closest body point of the
    body the vertex lies deepest behind (eq. 3.1), and, of the `NEIGHBOUR_PLANES` closest
    points of every such body, the one whose plane it lies deepest behind (the row of the
    step). The rows of the step are the K fine vertices of least slack at their plane, in no
    particular order (constraint generation: a candidate left out has slack to spare at X and
    is back in as soon as a step uses it up; the loop only stops once every candidate holds);
    chosen here by a partition (0.02 ms; a sort took 0.46 ms, XLA's float64 `top_k` on CPU
    ≈ 1.5 ms). Returns ``(closest [K], nearest [VV], plane [VV], rows [K])``. The samples'
    query runs on a second thread beside the body queries (1–9 % off the benchmark's fit,
    three alternated pairs on the 2-core machine). The body trees have leaves of 32 points
    and are queried with the fine vertices patch by patch (``problem.patches.members``), so
    consecutive queries walk the same nodes, and first only within `CONTACT_BAND` (the tree
    prunes the rest; the vertices matched beyond it are queried again): the benchmark's 14
    body queries took 86 ms instead of 122 ms. (Splitting each query over both cores,
    ``workers=-1``, made the benchmark's fit 7 % slower at the median on the loaded 2-core
    machine. A search in XLA warm-started from the last linearisation's answers, by descent
    over the fine mesh's and the body's vertex rings, is neither exact nor cheaper: between
    linearisations the fine vertices move 0.3–12 cm (median), the samples lie 7–14 cm off
    the surface, and the descent ended at a farther vertex for 14–304 of the benchmark's 3579
    samples, after 7–42 steps of 0.25 ms against ≈ 4.5 ms for the whole host query.)
    """

    def search(*arrays):
        # The callback receives jax.Arrays: as NumPy, the loop below dispatches no XLA ops
        # (each would compile once and cost a dispatch every call).
        fine, samples, sample_owner, points, normals, owner, margin, members = map(
            np.asarray, arrays
        )

        def closest_fine():
            tree = cKDTree(fine, leafsize=64, balanced_tree=False, compact_nodes=False)
            return tree.query(samples)[1].astype(np.int32)

        pending = _SEARCH_THREAD.submit(closest_fine)
        n_fine = fine.shape[0]
        # The fine vertices patch by patch: neighbouring queries walk the same tree nodes.
        order = members[members < n_fine]
        in_order = fine[order]
        queried = []
        for body in np.unique(owner):
            mine = np.flatnonzero(owner == body)
            count = min(NEIGHBOUR_PLANES, mine.size)
            tree = _body_tree(points[mine].tobytes())
            # Within the band first (the search prunes the rest); below, the vertices matched
            # to the body beyond it, and those with fewer than `count` points within it.
            found = tree.query(in_order, k=count, distance_upper_bound=CONTACT_BAND)
            distance, index = (np.empty_like(a).reshape(n_fine, count) for a in found)
            distance[order], index[order] = (a.reshape(n_fine, count) for a in found)
            queried.append((body, mine, count, tree, distance, index))
        closest = pending.result()
        every = np.arange(n_fine)
        nearest, plane = np.full((2, n_fine), -1, np.int32)
        nearest_value, plane_value = np.full((2, n_fine), np.inf)
        plane_offsets = np.sum(points * normals, axis=1) - margin  # (v − v̂)·n̂ + margin = v·n̂ − this
        for body, mine, count, tree, distance, index in queried:
            candidate = distance[:, 0] <= CONTACT_BAND
            candidate[closest[sample_owner == body]] = True
            redo = np.flatnonzero(candidate & np.isinf(distance[:, -1]))
            if redo.size:
                found = tree.query(fine[redo], k=count)
                distance[redo], index[redo] = (a.reshape(redo.size, count) for a in found)
            index = mine[np.where(candidate[:, None], index, 0)]  # the others are never read
            value = np.einsum("fc,fkc->fk", fine, np.take(normals, index, axis=0))
            value -= plane_offsets[index]
            deepest = np.argmin(value, axis=1)
            choices = ((nearest, nearest_value, 0), (plane, plane_value, deepest))
            for best, best_value, pick in choices:
                better = candidate & (value[every, pick] < best_value)
                best[better] = index[every, pick][better]
                best_value[better] = value[every, pick][better]
        # The K rows of least slack, in no particular order (a partition, not a sort).
        rows = np.argpartition(plane_value, n_rows - 1)[:n_rows].astype(np.int32)
        # Separate buffers: rows of one array would share memory with each other.
        return closest, nearest.copy(), plane.copy(), rows

    n_rows = min(problem.samples.shape[0], fine.shape[0])
    shapes = (
        jax.ShapeDtypeStruct(problem.samples.shape[:1], jnp.int32),
        jax.ShapeDtypeStruct(fine.shape[:1], jnp.int32),
        jax.ShapeDtypeStruct(fine.shape[:1], jnp.int32),
        jax.ShapeDtypeStruct((n_rows,), jnp.int32),
    )
    arguments = (
        problem.samples,
        problem.owner,
        problem.body_points,
        problem.body_normals,
        problem.body_owner,
        problem.margin,
        problem.patches.members,
    )
    return jax.pure_callback(search, shapes, fine, *arguments, vmap_method="sequential")


@lru_cache(maxsize=8)
def _body_tree(points: bytes) -> cKDTree:
    """The k-d tree of a body's supported points (float64 [B, 3] as bytes), built once: the
    bodies stay fixed while the fit searches them ≈ 15 times a fit (≈ 1 ms a build)."""
    return cKDTree(np.frombuffer(points).reshape(-1, 3), leafsize=32)


def _energy(problem, X, lin: Linearisation, tau, rho, sigma) -> Float[Array, ""]:
    """E^sds at control vertices X with the correspondences of ``lin`` (sec. 3.4)."""
    # S̄ X patch by patch: the dense [VV, V] product reads 9 MB (≈ 2 ms a call on the benchmark).
    fine = _stencil_times(problem.patches, X, problem.subdivision.shape[0])
    difference = problem.samples - fine[lin.closest]
    along_normal = jnp.sum(difference * lin.surface_normals, axis=1)
    data = jnp.sum(rho * ((1 - tau) * jnp.sum(difference**2, axis=1) + tau * along_normal**2))
    smooth = sigma * jnp.sum((problem.laplacian @ X) ** 2)
    anchor = jnp.sum(problem.gamma * jnp.sum((X - problem.initial) ** 2, axis=1))
    return data + smooth + anchor


def _violation(lin: Linearisation) -> Float[Array, ""]:
    """The deepest violation of eq. 3.1's constraints at the linearisation point, metres.

    Over the fine vertices matched to samples (the rows of eq. 3.1); the band rows of the
    other vertices only keep later matches in front of the body.
    """
    return jnp.maximum(0.0, -jnp.min(lin.clearance[lin.closest]))


def _step(
    problem,
    X,
    lin: Linearisation,
    tau,
    rho,
    sigma,
    settings: FitSettings,
    tol: float | Float[Array, ""],
) -> ConstrainedLSQResult:
    """Algorithm 3.1, step 4: solve the constrained least-squares problem of eq. 3.1 to ``tol``."""
    P, q, G, h = linearised_qp(problem, X, lin, tau, rho, sigma, settings)
    times, transpose_times, gram = _constraint_operators(problem, lin)
    return inequality_qp(
        P,
        q,
        G,
        h,
        tol=tol,
        max_iterations=settings.qp_iterations,
        x_start=X.T.reshape(-1),
        weighted_gram=gram,
        products=(times, transpose_times),
        largest_entry=_largest_constraint_entry(problem, lin),
    )


def _largest_constraint_entry(problem: FitProblem, lin: Linearisation) -> Float[Array, ""]:
    """``max |G_ij|`` of the non-penetration rows ``n̂ ⊗ S̄_f`` of `linearised_qp` (fixed
    columns zero), from the stencils: the loop's solves then never read the dense G."""
    patches = problem.patches
    free = problem.free[patches.columns][:, :, None]
    largest = jnp.max(jnp.abs(patches.stencils) * free, axis=1)[..., None]  # [P, F, 1]
    stencil = _to_fine(patches, largest, problem.subdivision.shape[0])
    normal = jnp.max(jnp.abs(lin.plane_normals), axis=1)
    return jnp.max(jnp.where(lin.active, normal * stencil[lin.rows, 0], 0.0), initial=0.0)


def _to_fine(patches: PatchStencils, local: Float[Array, "P F c"], n_fine: int):
    """Per-member values of the patches [P, F, c] as per-fine-vertex values [VV, c] (every
    fine vertex is a member of one patch; the padding members land past the end)."""
    placed = jnp.zeros((n_fine + 1, local.shape[-1]), local.dtype).at[patches.members].set(local)
    return placed[:n_fine]


def _stencil_times(patches: PatchStencils, Y: Float[Array, "V c"], n_fine: int):
    """``S̄ Y`` [VV, c], patch by patch (a fine vertex's row of S̄ lives on its patch's columns)."""
    local = jnp.einsum("plf,plc->pfc", patches.stencils, Y[patches.columns])
    return _to_fine(patches, local, n_fine)


def _stencil_transpose_times(patches: PatchStencils, values: Float[Array, "VV c"], n_control: int):
    """``S̄ᵀ values`` [V, c], patch by patch (the dense product with the transposed [VV, V]
    matrix costs ≈ 1.3 ms on CPU, this ≈ 0.1 ms)."""
    padded = jnp.concatenate([values, jnp.zeros((1, values.shape[1]), values.dtype)])
    local = patches.stencils @ padded[patches.members]  # [P, L, c]
    return jnp.zeros((n_control, values.shape[1]), values.dtype).at[patches.columns].add(local)


def _constraint_operators(problem: FitProblem, lin: Linearisation):
    """``x ↦ G x``, ``z ↦ Gᵀ z`` and ``(d, M) ↦ M + Gᵀ diag(d) G`` of the non-penetration
    rows of `linearised_qp` (the operators `inequality_qp` takes).

    Row r is ``n̂_r ⊗ S̄_f`` (f = ``lin.rows[r]``) with the fixed vertices' columns zeroed. All
    three run patch by patch on ``problem.patches`` (S̄_f is a row of its patch's stencil).
    The products go one x-, y-, z-block at a time: small batched products and a scatter of
    P · L entries instead of gathers of every row's stencil from [V, 3] (≈ 5× faster on CPU).
    The Gram matrix is `stencil_gram`'s upper triangle, added into M (a copy of P). (Its
    weights ``d n̂ n̂ᵀ`` have rank one, as the rows hold distinct fine vertices; the three
    products ``(n̂_a d B)(n̂_b B)ᵀ``, b ≥ a, that this allows were slower: 1.47 against
    0.84 ms for the GEMMs, and their right factors cost 2 ms a solve.)
    """
    patches = problem.patches
    n = problem.initial.shape[0]
    n_fine = problem.subdivision.shape[0]
    n_rows = lin.rows.shape[0]
    members = patches.members.reshape(-1)
    # Where each row's fine vertex sits among the patch members, and each member's row
    # (n_rows: none; padding members are n_fine).
    slot = (
        jnp.zeros(n_fine + 1, jnp.int32).at[members].set(jnp.arange(members.size, dtype=jnp.int32))
    )
    row_slot = slot[lin.rows]
    row_of = (
        jnp.full(n_fine + 1, n_rows, jnp.int32)
        .at[lin.rows]
        .set(jnp.arange(n_rows, dtype=jnp.int32))
    )
    member_row = row_of[patches.members]  # [P, F]
    normals = jnp.where(lin.active[:, None], lin.plane_normals, 0.0)
    normals = jnp.concatenate([normals, jnp.zeros((1, 3), normals.dtype)])
    member_normals = [normals[:, a][member_row] for a in range(3)]  # [P, F] each
    stencils = patches.stencils * problem.free[patches.columns][:, :, None]  # [P, L, F]
    # The fixed columns are zero in the stencils, so the Gram matrix needs no masking (and M,
    # which holds P's identity rows for them, keeps those).
    free_patches = eqx.tree_at(lambda p: p.stencils, patches, stencils)
    outer = lin.plane_normals[:, :, None] * lin.plane_normals[:, None, :]

    def times(x):
        blocks = x.reshape(3, n)
        value = sum(
            member_normals[a] * jnp.einsum("plf,pl->pf", stencils, blocks[a][patches.columns])
            for a in range(3)
        )
        return value.reshape(-1)[row_slot]

    def transpose_times(z):
        member_z = jnp.concatenate([z, jnp.zeros(1, z.dtype)])[member_row]
        blocks = [
            jnp.zeros(n, z.dtype)
            .at[patches.columns]
            .add(jnp.einsum("plf,pf->pl", stencils, member_z * member_normals[a]))
            for a in range(3)
        ]
        return jnp.concatenate(blocks)

    def gram(d, M):  # M + Gᵀ diag(d) G, upper triangle (`inequality_qp` reads no more)
        d = jnp.where(lin.active, d, 0.0)
        weights = jax.ops.segment_sum(d[:, None, None] * outer, lin.rows, n_fine)
        return stencil_gram(free_patches, weights, n, add_to=M)

    return times, transpose_times, gram


def linearised_qp(
    problem: FitProblem,
    X: Float[Array, "V 3"],
    lin: Linearisation,
    tau: Float[Array, ""],
    rho: Float[Array, " K"],
    sigma: Float[Array, ""],
    settings: FitSettings,
) -> tuple[Float[Array, "n n"], Float[Array, " n"], Float[Array, "K n"], Float[Array, " K"]]:
    """The quadratic program ``min ½xᵀPx + qᵀx s.t. Gx ≥ h`` of one step (eq. 3.1, A.1).

    ``x`` holds the control coordinates ordered x-block, y-block, z-block as in A.1
    (``n = 3V``); ``½xᵀPx + qᵀx`` is E^sds of the linearisation up to a constant. Fixed
    vertices keep their rows as identity equations, so the shapes do not depend on them.
    ``G`` holds the non-penetration rows of ``lin`` (`Linearisation`), zero (and ``h = −1``)
    where a row is padding. Exposed for comparisons with other QP solvers
    (``benchmarks/fit.py``).
    """
    n = X.shape[0]
    dtype = X.dtype
    n_fine = problem.subdivision.shape[0]
    # Per-sample 3 × 3 weight: ρ((1−τ) I + τ n nᵀ), the point-to-point / tangential blend,
    # summed over the samples that share a fine vertex.
    eye = jnp.eye(3, dtype=dtype)
    outer = lin.surface_normals[:, :, None] * lin.surface_normals[:, None, :]
    W = rho[:, None, None] * ((1 - tau) * eye[None] + tau * outer)
    data = stencil_gram(problem.patches, jax.ops.segment_sum(W, lin.closest, n_fine), n)
    pulled = jax.ops.segment_sum(jnp.einsum("kab,kb->ka", W, problem.samples), lin.closest, n_fine)
    linear_data = _stencil_transpose_times(problem.patches, pulled, n).T  # [3, V]
    LtL = problem.laplacian.T @ problem.laplacian
    # tr(data) = Σ_k tr(W_k) ||S̄_f||² (f the sample's fine vertex), without reading the
    # [3V, 3V] matrix (its diagonal is a select over all of it: ≈ 0.9 ms a step).
    stencil_norms = _to_fine(
        problem.patches, jnp.sum(problem.patches.stencils**2, axis=1)[..., None], n_fine
    )
    data_trace = jnp.sum(jnp.trace(W, axis1=1, axis2=2) * stencil_norms[lin.closest, 0])
    prox_weight = settings.damping * data_trace / (3 * n)
    prox = jnp.full_like(problem.gamma, jax.lax.stop_gradient(prox_weight))
    diagonal = problem.gamma + prox  # γ_j and the proximal term, per control vertex
    P = 2.0 * (data + jnp.kron(eye, sigma * LtL + jnp.diag(diagonal)))
    q = -2.0 * (
        linear_data + (problem.gamma[:, None] * problem.initial + prox[:, None] * X).T
    ).reshape(3 * n)
    # Non-penetration rows n̂ᵀ S̄_f x ≥ n̂·v̂ − margin.
    normals = lin.plane_normals
    stencils = problem.subdivision[lin.rows]
    G = (normals[:, :, None] * stencils[:, None, :]).reshape(-1, 3 * n)
    h = jnp.sum(normals * lin.plane_points, axis=1) - problem.margin
    G = jnp.where(lin.active[:, None], G, 0.0)
    h = jnp.where(lin.active, h, -1.0)
    # Hard-fixed vertices: identity rows x_j = x⁰_j, their columns moved to the right side.
    free = jnp.tile(problem.free, 3)
    x_fixed = (1 - free) * problem.initial.T.reshape(3 * n)
    q = free * (q + P @ x_fixed) - (1 - free) * x_fixed
    P = free[:, None] * P * free[None, :] + jnp.diag(1 - free)
    # The fixed columns' part of G x, from S̄ (not from G: the loop's solves then never read G).
    fixed_V = (1 - problem.free)[:, None] * problem.initial
    fixed_fine = _stencil_times(problem.patches, fixed_V, n_fine)
    h = h - jnp.sum(jnp.where(lin.active[:, None], normals, 0.0) * fixed_fine[lin.rows], axis=1)
    G = G * free[None, :]
    return P, q, G, h
