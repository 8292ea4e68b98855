"""A design session: the state of the interactive seat-design process of thesis sec. 3.6.1.

The thesis ran this loop in Rhinoceros + Grasshopper + MATLAB; here it is a plain Python object
that the viser GUI (`ergojax.app.server`) drives and that tests drive without a browser. It
holds

* a scenario of bodies: each a body preset (or its own `Body`), a pose (named, or a frame of a
  BVH capture), a placement ``x ↦ R x + t`` and the body parts to support (torso, legs, arms,
  head: sec. 3.6.1);
* the control mesh (a flat patch, a synthesised seat or a quad OBJ) with, per control vertex,
  whether it is free, softly held at its initial position (weight γ) or fixed;
* the fitting parameters σ, τ_max, γ, the subdivision level and the iteration count;

and runs the operations of sec. 3.6.1: fit the surface (sec. 3.4), relax a pose onto it
(sec. 3.5), synthesise a seat from a pose (sec. 4.3), evaluate contact pressure and comfort
metrics, export the surface. Heavy results are cached and dropped when their inputs change.
"""

import dataclasses
import os
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ergojax.app.placement import check_rotation, check_translation, grounded_pose, place_posed
from ergojax.app.surface_pressure import surface_pressure
from ergojax.body import (
    ANSUR_II,
    POSES,
    Body,
    PosedBody,
    load_bvh,
    percentile_body,
    pose_body,
    pose_vector,
)
from ergojax.body.export import vertex_colors
from ergojax.errors import (
    ErgoJaxError,
    FileFormatError,
    MeshError,
    NameLookupError,
    RangeError,
    ShapeError,
)
from ergojax.fit import (
    chair_control_mesh,
    fit_surface,
    fit_target,
    flat_patch,
    load_control_mesh,
)
from ergojax.mesh import save_mesh
from ergojax.pressure import (
    BODY_PARTS,
    Reactions,
    importance_map,
    part_membership,
    reaction_forces,
    supportable,
)
from ergojax.pressure.reaction import GRAVITY
from ergojax.solvers import BlockQPStatus
from ergojax.subdiv import SparseOperator, catmull_clark_matrix

#: Body presets by name: ANSUR II stature and weight percentiles (`ergojax.body.ANSUR_II`).
BODY_PRESETS: dict[str, tuple[str, int]] = {
    f"{sex} {percentile}th percentile": (sex, percentile) for sex, percentile in sorted(ANSUR_II)
}
DEFAULT_PRESET = "male 50th percentile"
#: Where the support importance ρ comes from: the reaction-force QP of sec. 4.2.2
#: ("reactions") or the fast normal-only importance map of sec. 3.3.2 ("importance").
SUPPORT_MODELS = ("reactions", "importance")
EXPORT_FORMATS = ("glb", "obj", "stl")
#: Per-control-vertex constraint states: 0 free, 1 held at its initial position with weight γ,
#: 2 fixed (hard).
FREE, HELD, FIXED = 0, 1, 2


class DesignParameters(eqx.Module):
    """Fitting parameters of sec. 3.4 that the designer sets with sliders.

    Attributes:
        sigma: σ ≥ 0, weight of the cotangent-Laplacian smoothing term of E^sds (m⁴ per unit
            of ρ, `ergojax.fit.fit_surface`).
        tau_max: τ_max ∈ [0, 1], the final blend towards the point-to-plane distance.
        gamma: γ ≥ 0, weight that pulls held control vertices to where they were before the fit.
        levels: subdivision level s of the fitted surface (1-4).
        iterations: most outer iterations of algorithm 3.1.
        margin: soft-body margin of sec. 3.8.1 the surface may sink into the body, metres.
        min_importance: body vertices with ρ at or below this are left out of the fit (fewer
            samples, faster fits; 0 keeps every supported vertex with ρ > 0).
        contact_distance: metres; body vertices this close to the surface are in contact when
            contact pressure and comfort metrics are evaluated.
    """

    sigma: float = 1e-4
    tau_max: float = 0.5
    gamma: float = 0.0
    levels: int = 3
    iterations: int = 10
    margin: float = 0.0
    min_importance: float = 0.05
    contact_distance: float = 0.02

    def __check_init__(self):
        checks = (
            ("sigma", self.sigma >= 0, "σ must be ≥ 0"),
            ("tau_max", 0 <= self.tau_max <= 1, "τ_max must lie in [0, 1]"),
            ("gamma", self.gamma >= 0, "γ must be ≥ 0"),
            ("levels", 1 <= self.levels <= 4, "the subdivision level must be 1-4"),
            ("iterations", self.iterations >= 1, "iterations must be ≥ 1"),
            ("margin", self.margin >= 0, "the margin must be ≥ 0 m"),
            ("min_importance", 0 <= self.min_importance < 1, "min_importance must lie in [0, 1)"),
            ("contact_distance", self.contact_distance > 0, "contact_distance must be > 0"),
        )
        for name, ok, message in checks:
            value = getattr(self, name)
            if not np.isfinite(value) or not ok:
                raise RangeError(f"{message}, got {name}={value!r}")


@dataclasses.dataclass
class PlacedPose:
    """One body of the scenario.

    Attributes:
        label: name shown in the GUI.
        body: the skinned `Body`.
        pose: the 66-vector (angles in radians, root translation in metres).
        rotation: placement rotation R [3, 3].
        translation: placement translation t [3], metres.
        parts: supported body parts (keys of `ergojax.pressure.BODY_PARTS`).
    """

    label: str
    body: Body
    pose: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    parts: tuple[str, ...]
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)


class Evaluation(eqx.Module):
    """Contact pressure and comfort of the current surface for every body.

    Attributes:
        body_pressure: contact pressure on each body's vertices [V_i], N/m².
        seat_pressure: pressure on the fine surface vertices [S], N/m² (all bodies summed).
        metrics: per body, `ergojax.seat.comfort_metrics` (table 4.1) without its reactions;
            empty when no body vertex is within the contact distance.
        notes: one line per body whose reactions did not solve (e.g. not enough contact).
    """

    body_pressure: tuple[np.ndarray, ...]
    seat_pressure: np.ndarray
    metrics: tuple[dict, ...]
    notes: tuple[str, ...]


class DesignSession:
    """The state of one seat design (module docstring) and its operations.

    Args:
        spacing: marching-cubes spacing of the manikins in metres (`ergojax.body.manikin`);
            larger is coarser and faster. Default: the manikin's own default.
        support: `SUPPORT_MODELS` entry that turns a posed body into the importance ρ.
        parameters: the initial `DesignParameters`.
        key: seed of the `jax.random` key used for seat synthesis.

    Raises:
        NameLookupError: an unknown support model.
    """

    def __init__(
        self,
        *,
        spacing: float | None = None,
        support: str = "reactions",
        parameters: DesignParameters | None = None,
        key: int = 0,
    ):
        if support not in SUPPORT_MODELS:
            raise NameLookupError(f"unknown support model {support!r}; use one of {SUPPORT_MODELS}")
        self.spacing = spacing
        self.support = support
        self.parameters = DesignParameters() if parameters is None else parameters
        self.key = jax.random.key(key)
        self.entries: list[PlacedPose] = []
        self.control_V = np.zeros((0, 3))
        self.rest_V = self.control_V
        self.quads = np.zeros((0, 4), dtype=np.int64)
        self.constraint = np.zeros(0, dtype=np.int8)
        self.selected = np.zeros(0, dtype=bool)
        self.last_fit = None
        self.last_fit_seconds = float("nan")
        self.last_relax = None
        self.last_seat = None
        self.evaluation: Evaluation | None = None
        self._presets: dict[str, Body] = {}
        self._subdivision: dict = {}

    # -- bodies --------------------------------------------------------------------------------

    def preset_body(self, preset: str) -> Body:
        """The manikin of a `BODY_PRESETS` name (built once per session)."""
        if preset not in BODY_PRESETS:
            raise NameLookupError(
                f"unknown body preset {preset!r}; choose from {list(BODY_PRESETS)}"
            )
        if preset not in self._presets:
            options = {} if self.spacing is None else {"spacing": self.spacing}
            self._presets[preset] = percentile_body(*BODY_PRESETS[preset], **options)
        return self._presets[preset]

    def add_body(
        self,
        preset: str = DEFAULT_PRESET,
        pose: str = "upright",
        *,
        parts: tuple[str, ...] = ("torso", "legs"),
        translation=(0.0, 0.0, 0.0),
        rotation=None,
        body: Body | None = None,
    ) -> int:
        """Add a body in a named pose (`ergojax.body.POSES`) to the scenario.

        Args:
            preset: a `BODY_PRESETS` name (ignored when ``body`` is given).
            pose: a key of `POSES`.
            parts: body parts to support.
            translation, rotation: the placement (default: where `POSES` puts the pose).
            body: a `Body` of your own (e.g. `ergojax.body.load_gltf_body`).

        Returns:
            The index of the new body.
        """
        if pose not in POSES:
            raise NameLookupError(f"unknown pose {pose!r}; valid poses: {', '.join(POSES)}")
        label = f"{pose} ({preset if body is None else 'custom body'})"
        body = self.preset_body(preset) if body is None else body
        return self._add(
            label, body, np.asarray(pose_vector(body, pose)), parts, rotation, translation
        )

    def add_bvh(
        self,
        path: str | os.PathLike,
        *,
        frame: int = 0,
        preset: str = DEFAULT_PRESET,
        parts: tuple[str, ...] = ("torso", "legs"),
    ) -> int:
        """Add a body in a pose captured in a BVH file (sec. 3.6.1, Perception Neuron captures).

        The joint angles of ``frame`` are kept; the root is moved so the lowest vertex rests on
        the floor under the Hips (place it with `place` afterwards).

        Raises:
            FileFormatError: unreadable file, or no joint maps to Hips.
            RangeError: ``frame`` outside the file.
        """
        motion = load_bvh(path)
        poses = motion.poses()
        if not 0 <= frame < len(poses):
            raise RangeError(f"frame {frame} is outside the {len(poses)} frames of {path}")
        body = self.preset_body(preset)
        pose = grounded_pose(body, poses[frame, :-3])
        return self._add(
            f"{Path(path).stem}[{frame}] ({preset})", body, pose, parts, None, (0.0, 0.0, 0.0)
        )

    def _add(self, label, body, pose, parts, rotation, translation) -> int:
        entry = PlacedPose(
            label=label,
            body=body,
            pose=np.asarray(pose, dtype=np.float64),
            rotation=np.eye(3) if rotation is None else check_rotation(rotation),
            translation=check_translation(translation),
            parts=_check_parts(parts),
        )
        self.entries.append(entry)
        self.evaluation = None
        return len(self.entries) - 1

    def remove_body(self, index: int) -> None:
        """Remove a body from the scenario."""
        self._entry(index)
        del self.entries[index]
        self.evaluation = None

    def place(self, index: int, *, rotation=None, translation=None) -> None:
        """Set the placement of a body: rotation R [3, 3] and/or translation t [3] (metres)."""
        entry = self._entry(index)
        if rotation is not None:
            entry.rotation = check_rotation(rotation)
        if translation is not None:
            entry.translation = check_translation(translation)
        entry._cache.clear()
        self.evaluation = None

    def set_parts(self, index: int, parts: tuple[str, ...]) -> None:
        """Choose which body parts of a pose the surface should support (sec. 3.6.1)."""
        entry = self._entry(index)
        entry.parts = _check_parts(parts)
        entry._cache.pop("support", None)
        entry._cache.pop("reactions", None)
        self.evaluation = None

    def set_pose(self, index: int, pose) -> None:
        """Replace the 66-vector of a body (e.g. after relaxation)."""
        entry = self._entry(index)
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != entry.pose.shape or not np.all(np.isfinite(pose)):
            raise ShapeError(f"a pose is 66 finite numbers, got shape {pose.shape}")
        entry.pose = pose
        entry._cache.clear()
        self.evaluation = None

    def posed(self, index: int) -> PosedBody:
        """The body ``index`` posed and placed in the world."""
        entry = self._entry(index)
        if "posed" not in entry._cache:
            dtype = entry.body.rest_vertices.dtype
            posed = pose_body(entry.body, jnp.asarray(entry.pose, dtype))
            entry._cache["posed"] = place_posed(
                posed, jnp.asarray(entry.rotation, dtype), jnp.asarray(entry.translation, dtype)
            )
        return entry._cache["posed"]

    def reactions(self, index: int) -> Reactions:
        """Reaction forces of the placed body supported at its chosen parts (sec. 4.2.2).

        Raises:
            ErgoJaxError: the chosen parts cannot hold the body (the message says which
                segment would fall).
        """
        entry = self._entry(index)
        if "reactions" not in entry._cache:
            posed = self.posed(index)
            members = part_membership(posed.weights, entry.parts) > 0.5
            result = reaction_forces(posed, supportable(posed.normals) & members)
            if int(result.status) != BlockQPStatus.SOLVED:
                raise ErgoJaxError(f"{entry.label}: {result.message}")
            entry._cache["reactions"] = result
        return entry._cache["reactions"]

    def support_force(self, index: int) -> np.ndarray:
        """How much support each body vertex needs, in newtons [V].

        "reactions": the magnitude of the reaction force; "importance": the importance map
        scaled so that it sums to the body weight (sec. 3.3.2 gives only its shape).
        """
        entry = self._entry(index)
        if "support" not in entry._cache:
            posed = self.posed(index)
            if self.support == "reactions":
                force = np.linalg.norm(np.asarray(self.reactions(index).force), axis=1)
            else:
                rho = np.asarray(
                    importance_map(
                        posed.vertices, posed.faces, skinning=posed.weights, parts=entry.parts
                    )
                )
                weight = float(np.sum(posed.segment_mass)) * GRAVITY
                force = rho * weight / max(float(rho.sum()), np.finfo(float).tiny)
            entry._cache["support"] = force
        return entry._cache["support"]

    def importance(self, index: int) -> np.ndarray:
        """ρ_k = ‖r_k‖ / max_i ‖r_i‖ of sec. 3.4 for the body ``index`` [V]."""
        force = self.support_force(index)
        peak = float(force.max(initial=0.0))
        if peak <= 0:
            raise ErgoJaxError(
                f"{self.entries[index].label}: no vertex of the supported parts "
                f"{self.entries[index].parts} can be supported; choose other parts"
            )
        return force / peak

    def _entry(self, index: int) -> PlacedPose:
        if not isinstance(index, int | np.integer) or not 0 <= index < len(self.entries):
            raise RangeError(f"no body {index!r}; the scenario has {len(self.entries)} bodies")
        return self.entries[index]

    # -- control mesh --------------------------------------------------------------------------

    def set_control_mesh(self, V, quads) -> None:
        """Start from a control mesh of quads (any design; every vertex free).

        Raises:
            MeshError: not all quads, or a topology Catmull-Clark cannot subdivide.
            ShapeError: V is not [n, 3].
        """
        V = np.asarray(V, dtype=np.float64)
        quads = np.asarray(quads)
        if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
            raise ShapeError(f"control vertices must be finite [n, 3], got shape {V.shape}")
        if quads.ndim != 2 or quads.shape[1] != 4:
            raise MeshError(
                f"the control mesh must be made of quads [F, 4], got faces of shape "
                f"{quads.shape}; re-mesh it with quads (e.g. quad-remesh in your CAD tool)"
            )
        catmull_clark_matrix(quads, V.shape[0], 1)  # validates the topology
        self.control_V = V
        self.rest_V = V  # the design the edits start from: its Laplacian smooths every fit
        self.quads = quads.astype(np.int64)
        self.constraint = np.full(V.shape[0], HELD, dtype=np.int8)
        self.selected = np.zeros(V.shape[0], dtype=bool)
        self.last_fit = None
        self.evaluation = None

    def load_control_mesh(self, path: str | os.PathLike) -> None:
        """Start from a quad OBJ file (`ergojax.fit.load_control_mesh` keeps its quads)."""
        if Path(path).suffix.lower() != ".obj":
            raise FileFormatError(f"{path}: a control mesh is read from an .obj file of quads")
        self.set_control_mesh(*load_control_mesh(path))

    def start_flat_patch(self, rows: int = 12, cols: int = 12, *, margin: float = 0.1) -> None:
        """Start from a flat patch (`ergojax.fit.flat_patch`) under the supported parts of the
        scenario: their footprint in x and z plus ``margin``, 1 cm below their lowest vertex
        with ρ > 0 (a sitter's feet when the legs are supported), so that no supported part
        pierces it: the fit then pulls it up against the body. (From a patch that cuts through
        the body, e.g. at the buttocks of a sitter whose shanks hang below, the fit first has to
        push it out of the legs, with steps that need not lower E^sds.)"""
        points, lows = [], []
        for index in range(len(self.entries)):
            V = np.asarray(self.posed(index).vertices)
            rho = self.importance(index)
            points.append(V[rho > 0])
            lows.append(V[rho > 0, 1].min())
        if not points:
            raise ErgoJaxError("add a body first: the patch is placed under the bodies")
        points = np.concatenate(points)
        lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
        centre = (float(lo[0] + hi[0]) / 2, min(lows) - 0.01, float(lo[2] + hi[2]) / 2)
        self.set_control_mesh(
            *flat_patch(
                rows, cols, width=float(hi[0] - lo[0]), depth=float(hi[2] - lo[2]), center=centre
            )
        )

    def start_chair(self, rows: int = 12, cols: int = 12) -> None:
        """Start from the simple chair control mesh of `ergojax.fit.chair_control_mesh`."""
        self.set_control_mesh(*chair_control_mesh(rows, cols))

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """The subdivision surface of the current control mesh: fine vertices [S, 3], quads."""
        operator, fine_quads = self._subdivide()
        V = operator(jnp.asarray(self.control_V))
        return np.asarray(V), fine_quads

    def _subdivide(self):
        if self.quads.shape[0] == 0:
            raise MeshError(
                "there is no control mesh yet; start from a flat patch, a seat or an OBJ"
            )
        key = (self.quads.tobytes(), self.control_V.shape[0], self.parameters.levels)
        if key not in self._subdivision:
            S, fine_quads = catmull_clark_matrix(
                self.quads, self.control_V.shape[0], self.parameters.levels
            )
            self._subdivision = {key: (SparseOperator.from_scipy(S), np.asarray(fine_quads))}
        return self._subdivision[key]

    # -- control vertex selection --------------------------------------------------------------

    def select(self, indices, *, add: bool = False) -> None:
        """Select control vertices (replacing the selection unless ``add``)."""
        indices = self._indices(indices)
        if not add:
            self.selected[:] = False
        self.selected[indices] = True

    def toggle(self, index: int) -> None:
        """Flip the selection of one control vertex."""
        self.selected[self._indices([index])] ^= True

    def select_boundary(self) -> None:
        """Select the boundary vertices of the control mesh (edges used by one quad)."""
        edges = np.sort(
            np.stack([self.quads, np.roll(self.quads, -1, axis=1)], -1).reshape(-1, 2), axis=1
        )
        unique, counts = np.unique(edges, axis=0, return_counts=True)
        self.selected[:] = False
        self.selected[unique[counts == 1].reshape(-1)] = True

    def set_constraint(self, state: int) -> None:
        """Mark the selected vertices free (`FREE`), held by γ (`HELD`) or fixed (`FIXED`)."""
        if state not in (FREE, HELD, FIXED):
            raise RangeError(f"constraint state must be FREE, HELD or FIXED, got {state!r}")
        self.constraint[self.selected] = state

    def move_selected(self, offset) -> None:
        """Move the selected control vertices by ``offset`` [3] (metres); the next fit starts
        there, so γ and fixing hold them where the designer put them."""
        offset = check_translation(offset)
        self.control_V = self.control_V.copy()
        self.control_V[self.selected] += offset
        self.evaluation = None

    def _indices(self, indices) -> np.ndarray:
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        n = self.control_V.shape[0]
        if np.any((indices < 0) | (indices >= n)):
            raise RangeError(f"control vertex indices must lie in [0, {n}), got {indices.tolist()}")
        return indices

    # -- operations ----------------------------------------------------------------------------

    def set_parameters(self, **changes) -> DesignParameters:
        """Change fitting parameters by name (σ: ``sigma``, τ_max: ``tau_max``, γ: ``gamma``,
        ``levels``, ``iterations``, ``contact_distance``); validated, see `DesignParameters`."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(DesignParameters)}
        if unknown:
            raise NameLookupError(f"unknown parameters {sorted(unknown)}")
        self.parameters = dataclasses.replace(self.parameters, **changes)
        self.evaluation = None
        return self.parameters

    def targets(self) -> tuple:
        """The scenario as `ergojax.fit.FitTarget`s: each placed body with its ρ and parts."""
        if not self.entries:
            raise ErgoJaxError("the scenario has no body; add one before fitting")
        return tuple(
            fit_target(self.posed(i), jnp.asarray(self.importance(i)), parts=entry.parts)
            for i, entry in enumerate(self.entries)
        )

    def fit(self):
        """Fit the control mesh to the scenario (sec. 3.4, algorithm 3.1) and keep the result.

        The fit starts from the current control mesh: held vertices are pulled back to where
        they are now with weight γ, fixed vertices stay put. The smoothing term uses the
        Laplacian of the design the session started from (``rest_V``), so pressing Fit again
        smooths the same way (a fitted mesh's own operator can be degenerate).

        Returns:
            The `ergojax.fit.FitResult`.
        """
        p = self.parameters
        targets = self.targets()
        start = time.perf_counter()
        result = fit_surface(
            self.control_V,
            self.quads,
            targets,
            levels=p.levels,
            sigma=p.sigma,
            tau_max=p.tau_max,
            gamma=p.gamma * (self.constraint == HELD),
            fixed=self.constraint == FIXED,
            iterations=p.iterations,
            margin=p.margin,
            min_importance=p.min_importance,
            rest_V=self.rest_V,
        )
        self.control_V = np.asarray(result.control_vertices, dtype=np.float64)
        self.last_fit_seconds = time.perf_counter() - start
        self.last_fit = result
        self.evaluation = None
        return result

    def synthesize(self, index: int = 0):
        """Replace the control mesh by a seat synthesised for body ``index`` (sec. 4.3.1).

        The ground ring is fixed (it stays on the floor); the rest is free.

        Returns:
            The `ergojax.seat.Seat`.

        Raises:
            UnsupportedPoseError: the template cannot support this pose (the message says why).
        """
        from ergojax.seat import synthesize_seat

        self.key, key = jax.random.split(self.key)
        seat = synthesize_seat(self.posed(index), self.reactions(index), key)
        self.set_control_mesh(np.asarray(seat.vertices), np.asarray(seat.quads))
        self.constraint[np.asarray(seat.ground)] = FIXED
        self.last_seat = seat
        return seat

    def relax(self, index: int = 0):
        """Relax the pose of body ``index`` onto the current surface (sec. 3.5).

        The surface is brought into the body's own frame (``R^T (x − t)``), so the placement
        stays as it is and only the joint angles and root translation change. The relaxed pose
        is kept only if it lowers the energy of sec. 3.5.

        Returns:
            The `ergojax.ik.RelaxResult`.
        """
        from ergojax.ik import relax_pose

        entry = self._entry(index)
        V, fine_quads = self.surface()
        local = (V - entry.translation) @ entry.rotation
        result = relax_pose(entry.body, entry.pose, (local, fine_quads), self.support_force(index))
        if float(result.energy) <= float(result.initial_energy):
            self.set_pose(index, np.asarray(result.pose))
        self.last_relax = result
        return result

    def evaluate(self) -> Evaluation:
        """Contact pressure on bodies and seat, and comfort metrics, for the current surface.

        Each body rests on its vertices within ``contact_distance`` of the surface; the
        measures are `ergojax.seat.comfort_metrics` (table 4.1, sec. 4.4).
        """
        from ergojax.seat import comfort_metrics

        V, fine_quads = self.surface()
        surface_V = jnp.asarray(V)
        distance = jnp.asarray(self.parameters.contact_distance, surface_V.dtype)
        seat = np.zeros(V.shape[0])
        body_pressure, metrics, notes = [], [], []
        for index, entry in enumerate(self.entries):
            posed = self.posed(index)
            pressure = np.zeros(posed.vertices.shape[0])
            try:
                measures = comfort_metrics(
                    posed, surface_V, fine_quads, contact_distance=self.parameters.contact_distance
                )
            except RangeError as error:  # nothing within the contact distance
                notes.append(f"{entry.label}: {error}")
                measures = {}
            else:
                reactions = measures.pop("reactions")
                if int(measures["status"]) == BlockQPStatus.SOLVED:
                    pressure = np.maximum(np.asarray(reactions.pressure), 0.0)
                    seat += np.asarray(
                        surface_pressure(
                            surface_V,
                            posed.vertices,
                            jnp.asarray(pressure, surface_V.dtype),
                            distance,
                        )
                    )
                else:
                    notes.append(f"{entry.label}: {reactions.message}")
            body_pressure.append(pressure)
            metrics.append({key: float(value) for key, value in measures.items()})
        self.evaluation = Evaluation(tuple(body_pressure), seat, tuple(metrics), tuple(notes))
        return self.evaluation

    # -- export --------------------------------------------------------------------------------

    def export(self, path: str | os.PathLike, format: str | None = None) -> Path:
        """Write the fitted surface: GLB (with the seat pressure as vertex colours once
        evaluated), OBJ (quads, for CAD) or STL (triangles, for fabrication).

        Args:
            path: output file.
            format: one of `EXPORT_FORMATS`; default from the file extension.

        Returns:
            The path written.
        """
        path = Path(path)
        format = (format or path.suffix.lstrip(".")).lower()
        if format not in EXPORT_FORMATS:
            raise FileFormatError(f"unknown export format {format!r}; use one of {EXPORT_FORMATS}")
        if path.suffix.lower() != f".{format}":
            path = path.with_suffix(f".{format}")
        V, fine_quads = self.surface()
        colors = None
        if format == "glb" and self.evaluation is not None:
            colors = vertex_colors(self.evaluation.seat_pressure, cmap="plasma", vmin=0.0)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_mesh(path, V, fine_quads, colors=colors)
        return path


def _check_parts(parts) -> tuple[str, ...]:
    parts = tuple(parts)
    unknown = [p for p in parts if p not in BODY_PARTS]
    if unknown:
        raise NameLookupError(f"unknown body parts {unknown}; choose from {sorted(BODY_PARTS)}")
    if not parts:
        raise RangeError("support at least one body part (torso, legs, arms or head)")
    return parts
