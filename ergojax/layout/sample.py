"""Layout synthesis with the trained transformer (sec. 5.3.3, "Inference").

Tokens are decoded one at a time with the key/value cache. Categories and the attributes of the
room, doors and windows are drawn by top-p (nucleus) sampling with p = 0.9; the attributes of the
other objects are the arg-max. Each slot's softmax is restricted to the tokens it may hold: the
room only as object 0, doors and windows only before the first free object (a late door or window
is thereby re-sampled as another category), ``STOP`` only after the room.

After each object, its box is tested against the boxes already placed: an overlap larger than
``overlap_threshold`` times the smaller box's area rejects the object, which is re-sampled from
its category token on; after ``max_resamples`` rejections in a row the layout restarts from its
conditioning prefix. Since a free object's attributes are arg-maxes, re-drawing a rejected
category would reproduce the same box: it is barred from the slot until an object is accepted.
Pairs of categories that may overlap (``scene.OVERLAP_ALLOWED``: a chair under a table, a lamp
on a stand), windows (set in the wall above the furniture) and chandeliers (hung from the
ceiling above it) are exempt. The same check rejects an object with more than
``outside_tolerance`` of its area outside the floor (the room's rectangle, or the condition's
floor polygon); doors and windows (``ROLES.wall``) sit in the walls and straddle the boundary, so
they are exempt. The default tolerance, 5 % of the object's area, is the one of
``evaluate.out_of_room_rate``; it leaves room for the half-bin quantisation of objects set
flush against a wall.

Everything is batched: ``batch_size`` decoding slots advance one token per step of a
``lax.while_loop``, each at its own position, so a layout that re-samples or restarts rewinds
alone while the others go on; a slot whose layout is finished takes the next layout of the queue
in the same step (continuous batching), so a slow layout holds up one slot, not the batch. Once
the queue is empty and the busy slots fit into a quarter of the batch, they move into a batch of
that size (down to 4 slots), so the tail of long layouts does not pay for the idle slots.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray

from ergojax.errors import RangeError, ShapeError
from ergojax.layout.geometry import box_corners, box_floor_area, box_frame, box_overlap_area
from ergojax.layout.model import LayoutModel, LayoutTransformer, init_cache
from ergojax.layout.scene import (
    CATEGORY_INDEX,
    DEFAULT_MAX_FLOOR_VERTICES,
    OVERLAP_ALLOWED,
    ROLES,
    Scene,
    validate_scene,
)
from ergojax.layout.tokens import (
    CATEGORY_OFFSET,
    PAD,
    RESOLUTION,
    START,
    STOP,
    TUPLE,
    Quantizer,
    attribute_ids,
    decode,
    encode,
    sequence_length,
)

_ROOM, _DOOR, _WINDOW = CATEGORY_INDEX["room"], CATEGORY_INDEX["door"], CATEGORY_INDEX["window"]
_CHANDELIER = CATEGORY_INDEX["chandelier"]


def collision_exempt() -> np.ndarray:
    """[31, 31] booleans: category pairs the intersection check ignores."""
    exempt = OVERLAP_ALLOWED.copy()
    for category in (_ROOM, _WINDOW, _CHANDELIER):
        exempt[category, :] = exempt[:, category] = True
    return exempt


class SampleOptions(eqx.Module):
    """Settings of :func:`sample`.

    They enter the jitted sampler as arrays, so changing them does not recompile.

    Attributes:
        top_p: nucleus mass for categories and room/door/window attributes.
        check_intersections: reject objects that overlap the ones already placed.
        overlap_threshold: rejected overlap, as a fraction of the smaller box's area.
        outside_tolerance: rejected part of an object outside the floor, as a fraction of its
            area (doors and windows exempt); 1 turns the floor check off.
        max_resamples: re-samples of one object before the layout restarts (thesis: 20).
        max_restarts: restarts before a layout is given up (``complete`` False).
        max_steps: decode steps of one layout before it is given up (default
            ``4 L (max_restarts + 1)``).
    """

    top_p: float = 0.9
    check_intersections: bool = True
    overlap_threshold: float = 0.1
    outside_tolerance: float = 0.05
    max_resamples: int = 20
    max_restarts: int = 10
    max_steps: int | None = None

    def __check_init__(self):
        if not 0 < self.top_p <= 1:
            raise RangeError(f"top_p must lie in (0, 1], got {self.top_p}")
        if self.overlap_threshold < 0 or self.max_resamples < 0 or self.max_restarts < 0:
            raise RangeError("overlap_threshold, max_resamples and max_restarts must be >= 0")
        if not 0 <= self.outside_tolerance <= 1:
            raise RangeError(f"outside_tolerance must lie in [0, 1], got {self.outside_tolerance}")

    def as_arrays(self, length: int) -> dict:
        """The settings as scalar arrays (the jitted sampler's dynamic arguments)."""
        max_steps = self.max_steps or 4 * length * (self.max_restarts + 1)
        return {
            "top_p": jnp.asarray(self.top_p, jnp.float32),
            "check_intersections": jnp.asarray(self.check_intersections, bool),
            "overlap_threshold": jnp.asarray(self.overlap_threshold, jnp.float32),
            "outside_tolerance": jnp.asarray(self.outside_tolerance, jnp.float32),
            "max_resamples": jnp.asarray(self.max_resamples, jnp.int32),
            "max_restarts": jnp.asarray(self.max_restarts, jnp.int32),
            "max_steps": jnp.asarray(max_steps, jnp.int32),
        }


class Samples(eqx.Module):
    """A batch of generated layouts.

    Attributes:
        scenes: the layouts [B, N] (a rectangular floor from the room, or the condition's).
        tokens: their token sequences [B, L].
        complete: the layout reached ``STOP`` within the restart and step limits [B].
        resamples: objects rejected by the intersection or floor check [B].
        restarts: restarts after ``max_resamples`` rejections in a row [B].
    """

    scenes: Scene
    tokens: Int[Array, "B L"]
    complete: Bool[Array, " B"]
    resamples: Int[Array, " B"]
    restarts: Int[Array, " B"]


def nucleus_sample(
    key: PRNGKeyArray, logits: Float[Array, "B V"], top_p: float
) -> Int[Array, " B"]:
    """Top-p sampling: draw from the smallest set of tokens whose probability reaches ``top_p``.

    A token is in the set when the tokens more probable than it hold less than ``top_p``. The
    smallest kept probability is found without sorting, by bisection on the bits of a float32
    threshold (31 halvings pin it exactly: positive floats order like their bit patterns), and
    the token is drawn by inverting the kept tokens' cumulative mass at one uniform per row.
    """
    probs = jax.nn.softmax(logits.astype(jnp.float32), axis=-1)

    def halve(_, bounds):
        low, high = bounds  # the mass above float(high) is below top_p, above float(low) not
        mid = low + (high - low) // 2
        above = jnp.where(probs > jax.lax.bitcast_convert_type(mid, jnp.float32)[:, None], probs, 0)
        fits = jnp.sum(above, axis=-1) < top_p
        return jnp.where(fits, low, mid), jnp.where(fits, mid, high)

    rows = logits.shape[0]
    bounds = (jnp.full(rows, -1, jnp.int32), jnp.full(rows, 0x3F800000, jnp.int32))  # (-, 1.0)
    _, high = jax.lax.fori_loop(0, 31, halve, bounds)
    smallest = jax.lax.bitcast_convert_type(high, jnp.float32)[:, None]
    mass = jnp.cumsum(jnp.where(probs >= smallest, probs, 0), axis=-1)
    u = jax.random.uniform(key, (rows, 1), jnp.float32)
    return jnp.argmax(mass > u * mass[:, -1:], axis=-1).astype(jnp.int32)


def _object_boxes(tokens, quantizer: Quantizer, max_objects: int):
    """Categories [B, N], box frames [B, N, 6] and areas [B, N] of every object slot."""
    tuples = tokens[:, 1 : 1 + TUPLE * max_objects].reshape(tokens.shape[0], max_objects, TUPLE)
    category = jnp.clip(tuples[..., 0] - CATEGORY_OFFSET, 0, OVERLAP_ALLOWED.shape[0] - 1)
    values = quantizer.from_bins(jnp.clip(tuples[..., 1:], 0, RESOLUTION - 1))
    frames = box_frame(
        values[..., 1], values[..., 2], values[..., 0], values[..., 3], values[..., 4]
    )
    return category, frames, values[..., 3] * values[..., 4]


def _collides(tokens, obj, quantizer, max_objects, exempt, threshold):
    """Whether object ``obj`` of each layout overlaps an earlier, non-exempt object."""
    category, frames, areas = _object_boxes(tokens, quantizer, max_objects)
    rows = jnp.arange(tokens.shape[0], dtype=jnp.int32)
    cand_cat, cand_frame, cand_area = category[rows, obj], frames[rows, obj], areas[rows, obj]
    overlap = box_overlap_area(cand_frame[:, None], frames)
    exempt = exempt[cand_cat[:, None], category]
    slots = jnp.arange(max_objects, dtype=jnp.int32)[None]
    earlier = (slots >= 1) & (slots < obj[:, None]) & ~exempt
    limit = threshold.astype(areas.dtype) * jnp.minimum(cand_area[:, None], areas)
    return jnp.any(earlier & (overlap > limit), axis=1)


def _outside(tokens, obj, quantizer, max_objects, floors, tolerance):
    """Whether object ``obj`` of each layout lies more than ``tolerance`` of its area outside
    its floor (``floors`` [B, P, 2]; ``None``: the rectangle of each layout's room token)."""
    category, frames, areas = _object_boxes(tokens, quantizer, max_objects)
    rows = jnp.arange(tokens.shape[0], dtype=jnp.int32)
    if floors is None:
        tuples = tokens[:, 1 : 1 + TUPLE].reshape(-1, TUPLE)
        room = quantizer.from_bins(jnp.clip(tuples[:, 1:], 0, RESOLUTION - 1))
        floors = box_corners(room[:, 1], room[:, 2], room[:, 0], room[:, 3], room[:, 4])
    cand_cat, cand_area = category[rows, obj], areas[rows, obj]
    inside = jax.vmap(box_floor_area)(frames[rows, obj], floors.astype(frames.dtype))
    exempt = jnp.asarray(ROLES.wall)[cand_cat] | (cand_cat == _ROOM)
    outside = cand_area - inside > tolerance.astype(areas.dtype) * cand_area
    return outside & ~exempt & (obj >= 1)


@eqx.filter_jit
def _sample_stream(
    model: LayoutModel,
    prefix_tokens: Int[Array, "n L"],
    prefix_length: Int[Array, " n"],
    floor_maps: Bool[Array, "n 64 64"] | None,
    floors: Float[Array, "n P 2"] | None,
    key: PRNGKeyArray,
    options: dict,
    slots: int,
):
    """Decodes ``n`` layouts through ``slots`` parallel decoding slots (continuous batching).

    A slot whose layout stops (or is given up) writes it out and takes the next layout of the
    queue in the same step, so the batch stays full until the queue runs dry and a layout that
    re-samples often holds up one slot, not the batch; the batch shrinks in the tail.
    """
    config, quantizer, max_objects = model.config, model.quantizer, model.max_objects
    n, length = prefix_tokens.shape
    network = LayoutTransformer(config)
    attribute = attribute_ids(length)
    vocab = jnp.arange(config.vocab_size, dtype=jnp.int32)
    is_category = (vocab >= CATEGORY_OFFSET) & (vocab < STOP)
    door_or_window = (vocab == CATEGORY_OFFSET + _DOOR) | (vocab == CATEGORY_OFFSET + _WINDOW)
    free_category = is_category & ~door_or_window & (vocab != CATEGORY_OFFSET + _ROOM)
    later_category = (is_category & (vocab != CATEGORY_OFFSET + _ROOM)) | (vocab == STOP)
    # the queue, with one idle row at index n for slots left without a layout
    queue_tokens = jnp.concatenate([prefix_tokens, prefix_tokens[:1]])
    queue_length = jnp.concatenate([prefix_length, jnp.ones(1, jnp.int32)])
    exempt = jnp.asarray(collision_exempt())

    def step(carry):
        (tokens, index, cache, attempts, resamples, restarts, age, free, banned, layout), (
            next_layout, out, key) = carry  # fmt: skip
        rows = jnp.arange(tokens.shape[0], dtype=jnp.int32)
        key, k_sample = jax.random.split(key)
        active = layout < n
        prefix = queue_length[layout]
        fed = index - 1
        logits, cache = network.apply(
            {"params": model.params},
            tokens[rows, fed][:, None],
            fed[:, None],
            attribute[fed][:, None],
            floor_map=None if floor_maps is None else floor_maps[jnp.minimum(layout, n - 1)],
            cache=cache,
        )
        logits = logits[:, 0]
        slot = attribute[index]
        obj = (index - 1) // TUPLE
        category_token = tokens[rows, 1 + TUPLE * obj]
        first, last = (obj == 0)[:, None], (obj >= max_objects)[:, None]
        allowed_category = jnp.where(
            first,
            (vocab == CATEGORY_OFFSET + _ROOM)[None],
            later_category[None] & ~(free[:, None] & door_or_window[None]),
        )
        allowed_category = jnp.where(last, (vocab == STOP)[None], allowed_category & ~banned)
        allowed = jnp.where((slot == 1)[:, None], allowed_category, (vocab < RESOLUTION)[None])
        logits = jnp.where(allowed, logits, -jnp.inf)
        structural = (
            (category_token == CATEGORY_OFFSET + _ROOM)
            | (category_token == CATEGORY_OFFSET + _DOOR)
            | (category_token == CATEGORY_OFFSET + _WINDOW)
        )
        drawn = jnp.where(
            (slot == 1) | structural,
            nucleus_sample(k_sample, logits, options["top_p"]),
            jnp.argmax(logits, axis=-1).astype(jnp.int32),
        )
        given = index < prefix
        token = jnp.where(given, tokens[rows, index], drawn)
        tokens = tokens.at[rows, index].set(token)
        free = free | ((slot == 1) & ~given & free_category[jnp.clip(token, 0, PAD)])

        finished_object = (slot == TUPLE) & ~given
        floor = None if floors is None else floors[jnp.minimum(layout, n - 1)]
        reject = (
            finished_object
            & options["check_intersections"]
            & (
                _collides(tokens, obj, quantizer, max_objects, exempt, options["overlap_threshold"])
                | _outside(tokens, obj, quantizer, max_objects, floor, options["outside_tolerance"])
            )
        )
        attempts = jnp.where(reject, attempts + 1, jnp.where(finished_object, 0, attempts))
        # a free object's attributes are arg-maxes: the same category would land in the same
        # place, so a rejected one is barred from this slot until an object is accepted
        bar = reject & free_category[jnp.clip(category_token, 0, PAD)]
        banned = banned | (bar[:, None] & (vocab[None] == category_token[:, None]))
        banned = banned & ~(finished_object & ~reject)[:, None]
        restart = reject & (attempts > options["max_resamples"])
        index = jnp.where(reject, 1 + TUPLE * obj, index + 1)
        index = jnp.where(restart, prefix, index)
        attempts = jnp.where(restart, 0, attempts)
        free = free & ~restart
        banned = banned & ~restart[:, None]
        resamples = resamples + reject.astype(jnp.int32)
        restarts = restarts + restart.astype(jnp.int32)
        age = age + 1
        stopped = token == STOP
        gave_up = (restarts > options["max_restarts"]) | (age >= options["max_steps"])
        recycle = stopped | gave_up  # idle slots recycle too, so they never run off the end
        finished = active & recycle

        # write the finished layouts out (idle slots write to the spare row n) ...
        target = jnp.where(finished, layout, n)
        out_tokens, out_complete, out_resamples, out_restarts = out
        out = (
            out_tokens.at[target].set(tokens),
            out_complete.at[target].set(stopped),
            out_resamples.at[target].set(resamples),
            out_restarts.at[target].set(restarts),
        )
        # ... and load the next ones of the queue into their slots
        rank = jnp.cumsum(finished.astype(jnp.int32)) - 1
        layout = jnp.where(finished, jnp.minimum(next_layout + rank, n), layout)
        next_layout = next_layout + jnp.sum(finished, dtype=jnp.int32)
        tokens = jnp.where(recycle[:, None], queue_tokens[layout], tokens)
        index = jnp.where(recycle, 1, index)
        reset = lambda a: jnp.where(recycle, 0, a)  # noqa: E731
        attempts, resamples, restarts, age = map(reset, (attempts, resamples, restarts, age))
        free = free & ~recycle
        banned = banned & ~recycle[:, None]
        state = (tokens, index, cache, attempts, resamples, restarts, age, free, banned, layout)
        return state, (next_layout, out, key)

    zeros = jnp.zeros(slots, jnp.int32)
    first = jnp.minimum(jnp.arange(slots, dtype=jnp.int32), n)
    out = (
        jnp.full((n + 1, length), PAD, jnp.int32), jnp.zeros(n + 1, bool),
        jnp.zeros(n + 1, jnp.int32), jnp.zeros(n + 1, jnp.int32),
    )  # fmt: skip
    state = (
        queue_tokens[first], jnp.ones(slots, jnp.int32), init_cache(config, slots), zeros, zeros,
        zeros, zeros, jnp.zeros(slots, bool), jnp.zeros((slots, config.vocab_size), bool), first,
    )  # fmt: skip
    shared = (jnp.asarray(min(slots, n), jnp.int32), out, key)
    sizes = [slots]  # the batch shrinks four-fold whenever the busy slots fit: a short tail
    while sizes[-1] // 4 >= 4:
        sizes.append(sizes[-1] // 4)
    for i, size in enumerate(sizes):
        if i:  # the busy slots move to the front and the idle ones beyond ``size`` are dropped
            order = jnp.argsort(state[-1] >= n, stable=True)[:size]
            state = jax.tree.map(lambda a, order=order: a[order], state)
        smaller = sizes[i + 1] if i + 1 < len(sizes) else 0

        def keep_going(carry, smaller=smaller):
            (*_, layout), (next_layout, *_) = carry
            busy = jnp.sum(layout < n)
            return (busy > 0) & ((next_layout < n) | (busy > smaller))

        state, shared = jax.lax.while_loop(keep_going, step, (state, shared))
    return tuple(a[:n] for a in shared[1])


def _prefix(model: LayoutModel, condition: Scene | None, n: int):
    length = sequence_length(model.max_objects)
    if condition is None:
        tokens = jnp.full((n, length), PAD, jnp.int32).at[:, 0].set(START)
        return tokens, jnp.ones(n, jnp.int32), None
    validate_scene(condition)
    if condition.x.ndim == 1:
        condition = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), condition)
    if condition.x.shape[0] != n:
        raise ShapeError(f"condition holds {condition.x.shape[0]} scenes but n={n}")
    if condition.x.shape[1] > model.max_objects:
        raise ShapeError(
            f"condition has {condition.x.shape[1]} slots; this model writes {model.max_objects}"
        )
    category = np.asarray(condition.category)
    mask = np.asarray(condition.mask)
    structural = mask & np.isin(category, (_ROOM, _DOOR, _WINDOW))
    given = structural.sum(axis=1)
    values = np.stack([np.asarray(getattr(condition, f)) for f in ("x", "y", "width", "depth")], -1)
    low, high = np.asarray(model.quantizer.low), np.asarray(model.quantizer.high)
    tol = 1e-6 * np.maximum(1.0, high - low)
    if np.any(((values < low - tol) | (values > high + tol)) & structural[..., None]):
        raise RangeError(
            "the condition's room, doors or windows lie outside the model's quantisation range "
            f"(x, y, width, depth from {low} to {high}); use a room of the training data's size"
        )
    kept = eqx.tree_at(lambda s: s.mask, condition, jnp.asarray(structural))
    kept = jax.tree.map(
        lambda a: (
            a.astype(model.quantizer.low.dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
        ),
        kept,
    )
    encoded = jax.vmap(lambda s: encode(s, model.quantizer)).__call__(kept)
    tokens = jnp.full((n, length), PAD, jnp.int32)
    width = min(length, encoded.tokens.shape[1])
    tokens = tokens.at[:, :width].set(jnp.where(encoded.mask, encoded.tokens, PAD)[:, :width])
    prefix = jnp.asarray(1 + TUPLE * given, jnp.int32)
    inside = jnp.arange(length, dtype=jnp.int32)[None] < prefix[:, None]
    tokens = jnp.where(inside, tokens, PAD).at[:, 0].set(START)
    return tokens, prefix, condition


def sample(
    model: LayoutModel,
    n: int,
    key: PRNGKeyArray,
    *,
    condition: Scene | None = None,
    options: SampleOptions | None = None,
    batch_size: int = 256,
) -> Samples:
    """Generate ``n`` layouts, unconditionally or conditioned on rooms, doors and windows.

    Args:
        model: a trained :class:`LayoutModel` (e.g. ``load_pretrained("bedroom")``).
        n: number of layouts.
        key: randomness; the same key gives the same layouts.
        condition: a scene (or ``n`` scenes) whose room, doors and windows are kept and whose
            other objects are replaced (room-conditioned synthesis); its floor (and for a
            floor-map model its floor map) is used. ``None`` samples everything.
        options: sampling and intersection-check settings (default :class:`SampleOptions`).
        batch_size: layouts decoded in parallel; a finished layout's slot takes the next one.

    Returns:
        :class:`Samples` with the layouts and their completion flags.
    """
    if n < 1 or batch_size < 1:
        raise RangeError(f"n and batch_size must be at least 1, got {n} and {batch_size}")
    if model.config.floor_encoder and condition is None:
        raise RangeError("this model conditions on a floor map: pass condition= with the rooms")
    options = SampleOptions() if options is None else options
    prefix_tokens, prefix_length, condition = _prefix(model, condition, n)
    floor_maps = condition.floor_map if model.config.floor_encoder else None
    floors = None if condition is None else jnp.asarray(condition.floor)
    tokens, complete, resamples, restarts = _sample_stream(
        model, prefix_tokens, prefix_length, floor_maps, floors, key,
        options.as_arrays(prefix_tokens.shape[1]), min(batch_size, n),
    )  # fmt: skip
    floor_vertices = DEFAULT_MAX_FLOOR_VERTICES if condition is None else condition.floor.shape[1]
    scenes = jax.vmap(lambda t: decode(t, model.quantizer, model.max_objects, floor_vertices))(
        tokens
    )
    if condition is not None:
        scenes = eqx.tree_at(
            lambda s: (s.floor, s.floor_mask, s.floor_map),
            scenes,
            (
                condition.floor.astype(scenes.x.dtype),
                condition.floor_mask,
                condition.floor_map,
            ),
        )
    return Samples(scenes, tokens, complete, resamples, restarts)


def sample_layouts(
    model: LayoutModel, n: int, key: PRNGKeyArray, *, condition: Scene | None = None, **options
) -> Scene:
    """``n`` generated layouts as one batched :class:`Scene` (see :func:`sample`).

    Keyword options are those of :class:`SampleOptions`. Layouts that did not complete (rare:
    every restart failed) are kept as generated; use :func:`sample` to see which.
    """
    return sample(model, n, key, condition=condition, options=SampleOptions(**options)).scenes
