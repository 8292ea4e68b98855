"""Sampling: nucleus sampling, intersection checks with re-sampling, conditioning, structure."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ergojax.errors import RangeError
from ergojax.layout.geometry import pairwise_overlap
from ergojax.layout.model import LayoutModel, init_params, preset
from ergojax.layout.sample import (
    SampleOptions,
    _outside,
    collision_exempt,
    nucleus_sample,
    sample,
)
from ergojax.layout.scene import CATEGORY_INDEX, ROLES, Scene, scene_at
from ergojax.layout.tokens import (
    CATEGORY_OFFSET,
    START,
    STOP,
    Quantizer,
    encode,
    sequence_length,
)

N = 8
THRESHOLD = 0.1
OUTSIDE = 0.05  # SampleOptions.outside_tolerance


@pytest.fixture(scope="module")
def model():
    """An untrained tiny model: random small boxes, so collisions are frequent."""
    config = preset("tiny", max_length=sequence_length(N) - 1)
    quantizer = Quantizer(
        jnp.asarray([-2.0, -2.0, 0.05, 0.05], jnp.float32),
        jnp.asarray([2.0, 2.0, 4.0, 4.0], jnp.float32),
    )
    return LayoutModel(init_params(config, jax.random.key(7)), quantizer, config, N, "bedroom")


def test_nucleus_set_matches_a_sorted_reference():
    """Draws stay in the top-p set built by sorting (NumPy), with the renormalised frequencies."""
    rng = np.random.default_rng(3)
    logits = rng.normal(size=(6, 40)).astype(np.float32) * np.asarray(
        [[0.5], [1], [2], [3], [4], [6]]
    )
    logits[:, 30:] = -np.inf  # masked tokens are never drawn
    draws = np.asarray(
        nucleus_sample(jax.random.key(1), jnp.asarray(np.repeat(logits, 3000, 0)), jnp.float32(0.9))
    ).reshape(6, 3000)
    for row, drawn in zip(logits, draws, strict=True):
        probs = np.exp(row - row.max())
        probs /= probs.sum()
        order = np.argsort(-probs)
        before = np.cumsum(probs[order]) - probs[order]
        kept = order[before < 0.9]
        assert set(np.unique(drawn)) <= set(kept.tolist())
        expected = np.zeros(40)
        expected[kept] = probs[kept] / probs[kept].sum()
        np.testing.assert_allclose(
            np.bincount(drawn, minlength=40) / drawn.size, expected, atol=0.03
        )


def _worst_overlaps(scenes: Scene) -> np.ndarray:
    exempt = collision_exempt()
    worst = []
    for i in range(scenes.x.shape[0]):
        s = scene_at(scenes, i)
        overlap = np.asarray(pairwise_overlap(s))
        area = np.asarray(s.width * s.depth)
        cat, mask = np.asarray(s.category), np.asarray(s.mask)
        ratio = overlap / np.maximum(np.minimum(area[:, None], area[None]), 1e-12)
        pairs = (
            mask[:, None] & mask[None] & ~exempt[cat[:, None], cat[None]] & ~np.eye(N, dtype=bool)
        )
        worst.append(np.max(np.where(pairs, ratio, 0)))
    return np.asarray(worst)


def _worst_outside(scenes: Scene, grid: int = 40) -> np.ndarray:
    """Largest fraction of a checked object's area outside its room, from a grid of points in
    each box tested against the room rectangle (slot 0) in the room's frame."""
    u = (np.arange(grid) + 0.5) / grid - 0.5
    du, dv = (a.ravel() for a in np.meshgrid(u, u))
    worst = []
    for i in range(scenes.x.shape[0]):
        s = jax.tree.map(np.asarray, scene_at(scenes, i))
        forward = np.stack([np.cos(s.orientation), np.sin(s.orientation)], -1)
        left = np.stack([-forward[:, 1], forward[:, 0]], -1)
        points = (
            np.stack([s.x, s.y], -1)[:, None]
            + (du[None, :, None] * s.depth[:, None, None]) * forward[:, None]
            + (dv[None, :, None] * s.width[:, None, None]) * left[:, None]
        )  # [N, grid², 2]
        rel = points - np.asarray([s.x[0], s.y[0]])
        along, across = rel @ forward[0], rel @ left[0]
        out = (np.abs(along) > s.depth[0] / 2) | (np.abs(across) > s.width[0] / 2)
        checked = s.mask & ~ROLES.wall[s.category] & (np.arange(N) > 0)
        worst.append(np.max(np.where(checked, out.mean(axis=1), 0)))
    return np.asarray(worst)


def _check_structure(samples) -> None:
    door, window = (CATEGORY_OFFSET + CATEGORY_INDEX[c] for c in ("door", "window"))
    for seq, done in zip(np.asarray(samples.tokens), np.asarray(samples.complete), strict=True):
        if not done:
            continue
        cats = seq[1 : 2 + 6 * N : 6]
        n = int(np.nonzero(cats == STOP)[0][0])
        assert cats[0] == CATEGORY_OFFSET + CATEGORY_INDEX["room"]
        structural = np.isin(cats[1:n], [door, window])
        # doors and windows only directly after the room (a late one is re-sampled)
        first_free = int(np.argmax(~structural)) if (~structural).any() else structural.size
        assert not structural[first_free:].any()
    assert samples.scenes.x.shape == (24, N)
    assert np.all(np.asarray(samples.scenes.category)[:, 0] == 0)


def test_intersection_check_rejects_overlapping_objects(model):
    key = jax.random.key(11)
    checked = SampleOptions(max_resamples=20, max_restarts=4)
    on = sample(model, 24, key, options=checked)
    off = sample(model, 24, key, options=SampleOptions(check_intersections=False))
    assert np.asarray(on.complete).mean() > 0.5
    assert np.all(np.asarray(on.tokens)[:, 0] == START)  # every layout written out, also those
    # finished after the batch shrank (24 slots, then 6)
    assert np.asarray(on.resamples).sum() > 0
    worst_on = _worst_overlaps(on.scenes)[np.asarray(on.complete)]
    assert np.all(worst_on <= THRESHOLD + 1e-5)
    assert np.any(_worst_overlaps(off.scenes) > THRESHOLD)  # without checks they do collide
    grid_error = 2 / 40  # a box edge cuts at most one row of the 40 x 40 point grid
    assert np.all(_worst_outside(on.scenes)[np.asarray(on.complete)] <= OUTSIDE + grid_error)
    assert np.any(_worst_outside(off.scenes) > OUTSIDE + grid_error)  # ... and leave the room
    assert np.asarray(off.resamples).sum() == 0
    _check_structure(on)
    _check_structure(off)
    np.testing.assert_array_equal(sample(model, 24, key, options=checked).tokens, on.tokens)


def test_floor_check_rejects_objects_outside_but_not_doors_and_windows(model):
    """Room 3.6 m square around 0 (walls at ±1.8 m); one candidate object in slot 1."""
    cases = [  # (object, rejected by the rectangle, rejected by the L-shaped floor)
        (("window", -1.8, 0.5, 0.0, 1.0, 0.2), False, False),  # half in the wall: exempt
        (("door", 1.8, -1.0, math.pi, 0.9, 0.3), False, False),
        (("bed", 1.5, 0.0, 0.0, 1.0, 1.0), True, True),  # 20 % beyond x = 1.8
        (("bed", 1.28, -1.0, math.pi / 2, 1.0, 1.0), False, False),  # 2 %: within tolerance
        (("bed", 1.0, 1.0, 0.0, 1.0, 1.0), False, True),  # in the L's missing quadrant
    ]
    l_shape = np.asarray(  # counter-clockwise, the quadrant x > 0.4, y > 0.4 cut away
        [[-1.8, -1.8], [1.8, -1.8], [1.8, 0.4], [0.4, 0.4], [0.4, 1.8], [-1.8, 1.8]], np.float32
    )
    scenes = [
        Scene.from_objects([c[0]], (3.6, 3.6), max_objects=N, dtype=jnp.float32) for c in cases
    ]
    scenes = jax.tree.map(lambda *a: jnp.stack(a), *scenes)
    floors = jnp.broadcast_to(jnp.asarray(l_shape), (len(cases), *l_shape.shape))

    @jax.jit
    def rejected(scenes, floors):
        tokens = jax.vmap(lambda s: encode(s, model.quantizer).tokens)(scenes)
        slot, tolerance = jnp.ones(len(cases), jnp.int32), jnp.float32(OUTSIDE)
        return (
            _outside(tokens, slot, model.quantizer, N, None, tolerance),
            _outside(tokens, slot, model.quantizer, N, floors, tolerance),
        )

    rectangle, l_floor = rejected(scenes, floors)
    np.testing.assert_array_equal(np.asarray(rectangle), [c[1] for c in cases])
    np.testing.assert_array_equal(np.asarray(l_floor), [c[2] for c in cases])


def test_room_conditioned_sampling_keeps_room_doors_windows(model):
    objects = [
        ("door", 1.5, -1.8, math.pi / 2, 0.9, 0.1),
        ("window", -2.0, 0.5, 0.0, 1.0, 0.1),
        ("bed", 0.0, 0.5, 3 * math.pi / 2, 1.0, 1.0),
    ]
    condition = Scene.from_objects(objects, (3.6, 3.6), max_objects=N, dtype=jnp.float32)
    out = sample(
        model, 6, jax.random.key(2), condition=condition, options=SampleOptions(max_restarts=4)
    )
    tokens = np.asarray(out.tokens)
    prefix = tokens[0, : 1 + 6 * 3]
    assert prefix[1] == CATEGORY_OFFSET + CATEGORY_INDEX["room"]
    assert prefix[7] == CATEGORY_OFFSET + CATEGORY_INDEX["door"]
    assert prefix[13] == CATEGORY_OFFSET + CATEGORY_INDEX["window"]
    np.testing.assert_array_equal(tokens[:, : 1 + 6 * 3], np.broadcast_to(prefix, (6, prefix.size)))
    np.testing.assert_allclose(out.scenes.floor[0], condition.floor, atol=1e-6)
    half = np.asarray(model.quantizer.bin_width)[1:] / 2
    got = np.asarray([out.scenes.x[0, 1], out.scenes.y[0, 1]])
    assert np.all(np.abs(got - np.asarray([1.5, -1.8])) <= half[:2] + 1e-6)


def test_bad_requests_raise(model):
    too_big = Scene.from_objects([], (30.0, 30.0), max_objects=N, dtype=jnp.float32)
    with pytest.raises(RangeError, match="quantisation range"):
        sample(model, 2, jax.random.key(0), condition=too_big)
    with pytest.raises(RangeError, match="at least 1"):
        sample(model, 0, jax.random.key(0))
    with pytest.raises(RangeError, match="top_p"):
        SampleOptions(top_p=0.0)
