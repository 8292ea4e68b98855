"""Training: eq. 5.10/5.11, the ablation weights, checkpoints and resume, data parallelism.

Mechanics tests (loss decrease, resume, data parallelism) use a cheap smooth stand-in for the
ergonomic loss so that they compile fast; the eq. 5.10 tests use the real ergonomic loss.
"""

import json
import math
import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ergojax.errors import FileFormatError, RangeError
from ergojax.layout.checkpoint import load_checkpoint, load_model, save_checkpoint, save_model
from ergojax.layout.costs import ergonomic_loss
from ergojax.layout.data import synthetic_dataset
from ergojax.layout.model import LayoutModel, init_params, preset
from ergojax.layout.scene import Scene
from ergojax.layout.tokens import (
    RESOLUTION,
    Quantizer,
    encode,
    quantizer_from_scenes,
    sequence_length,
)
from ergojax.layout.train import (
    VARIANTS,
    TrainConfig,
    TrainState,
    candidate_token_losses,
    data_loss_scale,
    ergonomic_token_losses,
    layout_loss,
    linearised_token_losses,
    make_optimizer,
    train,
    train_step,
    window_expectation,
)

N = 16
CONFIG = preset("tiny", max_length=sequence_length(N) - 1)
# the mechanics tests take the linearised L_E (one E gradient per layout: a short compile); the
# exact eq. 5.10 path is checked on its own below and through layout_loss in the ablation test
TRAIN_CONFIG = TrainConfig(
    variant="full", epochs=2, warmup_epochs=1, batch_size=8, seed=1, ergonomic_mode="linear",
    loss_scale_quantile=0.9,
)  # fmt: skip


def stand_in_loss(scene: Scene):
    """Smooth, cheap scene score: spread of the objects around the room centre plus facing."""
    real = scene.mask.at[0].set(False)
    spread = (scene.x - scene.x[0]) ** 2 + (scene.y - scene.y[0]) ** 2 + 0.2 * scene.width
    terms = spread + 0.5 * jnp.cos(scene.orientation) + 0.1 * scene.depth**2
    count = jnp.maximum(jnp.sum(real), 1).astype(scene.x.dtype)
    return jnp.sum(jnp.where(real, terms, 0)) / count / 4


batch_stand_in_loss = jax.vmap(stand_in_loss)  # the batch form train() takes; module-level: one jit
# the real E in batch form; batch_ergonomic_loss (same values, checked in test_costs) compiles both
# of its paths and takes twice as long to compile
vmapped_ergonomic_loss = jax.vmap(ergonomic_loss)


@pytest.fixture(scope="module")
def data():
    scenes = synthetic_dataset("bedroom", 24, 0.3, jax.random.key(5), max_objects=N).scenes
    return jax.tree.map(lambda a: a[:16], scenes), jax.tree.map(lambda a: a[16:], scenes)


def _small_scene(dtype):
    objects = [  # in token order: doors and windows first
        ("window", -2.0, 0.5, 0.0, 1.2, 0.1),
        ("bed", 0.0, 1.0, 3 * math.pi / 2, 1.6, 2.0),
        ("side_table", 1.1, 1.7, 3 * math.pi / 2, 0.4, 0.4),
        ("indoor_lamp", 1.1, 1.7, 3 * math.pi / 2, 0.2, 0.2),
        ("tv_stand", 0.0, -1.7, math.pi / 2, 1.2, 0.4),
        ("television", 0.0, -1.7, math.pi / 2, 1.0, 0.1),
    ]
    return Scene.from_objects(objects, (4.0, 4.0), max_objects=8, dtype=dtype)


def _reference_expectation(log_probs, sigma, circular):
    """Eq. 5.10 written out in NumPy."""
    p = np.exp(log_probs)
    best = int(np.argmax(p))
    offset = np.arange(p.size) - best
    if circular:
        offset = (offset + p.size // 2) % p.size - p.size // 2
    w = np.exp(-0.5 * (offset / sigma) ** 2) * p
    return best + np.sum(w * offset) / np.sum(w)


def test_window_expectation_matches_eq_5_10():
    logits = jax.random.normal(jax.random.key(0), (3, RESOLUTION), jnp.float64) * 3
    logits = logits.at[2, 1].set(20.0).at[2, 255].set(19.5)  # a peak next to the wrap-around
    log_probs = jax.nn.log_softmax(logits, axis=-1)
    circular = jnp.asarray([False, True, True])
    got = window_expectation(log_probs, 1.0, circular)
    for i in range(3):
        want = _reference_expectation(np.asarray(log_probs[i]), 1.0, bool(circular[i]))
        assert float(got[i]) == pytest.approx(want, abs=1e-9)
    assert float(got[2]) < 1.0  # pulled across 0 towards bin 255, not towards bin 128


@pytest.fixture
def swap_case():
    scene = _small_scene(jnp.float64)
    quantizer = Quantizer(jnp.asarray([-2.5, -2.5, 0.0, 0.0]), jnp.asarray([2.5, 2.5, 4.0, 4.0]))
    logits = jax.random.normal(jax.random.key(3), (sequence_length(8) - 1, 290), jnp.float64)
    return scene, quantizer, jax.nn.log_softmax(logits * 4, axis=-1)


_single_loss = jax.jit(stand_in_loss)


def _batch_of_one(tree):
    return jax.tree.map(lambda a: a[None], tree)


_NAMES = ("orientation", "x", "y", "width", "depth")


def _hand_swapped_loss(scene, quantizer, j, a, v):
    """The stand-in loss of ``scene`` with attribute a of object j set to (fractional) bin v."""
    low, high = np.asarray(quantizer.low), np.asarray(quantizer.high)
    value = (
        v * 2 * math.pi / RESOLUTION
        if a == 0
        else low[a - 1] + v * (high[a - 1] - low[a - 1]) / 255
    )
    field = getattr(scene, _NAMES[a])
    swapped = eqx.tree_at(lambda s: getattr(s, _NAMES[a]), scene, field.at[j].set(value))
    return float(_single_loss(swapped))


@jax.jit
def _exact_losses(log_probs, scene, quantizer):
    losses, valid = ergonomic_token_losses(
        log_probs[None], _batch_of_one(scene), quantizer, batch_stand_in_loss, 1.0
    )
    return losses[0], valid[0]


def test_vectorised_ergonomic_loss_equals_per_token_loop(swap_case):
    scene, quantizer, log_probs = swap_case
    losses, valid = _exact_losses(log_probs, scene, quantizer)
    n_objects = int(np.asarray(scene.mask).sum())
    for t in range(losses.shape[0]):
        j, a = 1 + t // 5, t % 5
        assert bool(valid[t]) == (j < n_objects)
        row = 6 * j + a + 1  # the logits row that predicts attribute a of object j
        v = _reference_expectation(np.asarray(log_probs[row, :RESOLUTION]), 1.0, a == 0)
        expected = _hand_swapped_loss(scene, quantizer, j, a, v)
        assert float(losses[t]) == pytest.approx(expected, rel=1e-9, abs=1e-12)


@jax.jit
def _candidate_losses(log_probs, scene, quantizer):
    losses, valid = candidate_token_losses(
        log_probs[None], _batch_of_one(scene), quantizer, batch_stand_in_loss, 3
    )
    return losses[0], valid[0]


def test_candidate_loss_is_the_expected_loss_over_the_three_likeliest_values(swap_case):
    scene, quantizer, log_probs = swap_case
    losses, valid = _candidate_losses(log_probs, scene, quantizer)
    for t in np.flatnonzero(np.asarray(valid)):
        j, a = 1 + t // 5, t % 5
        p = np.exp(np.asarray(log_probs[6 * j + a + 1, :RESOLUTION]))
        top = np.argsort(-p)[:3]
        expected = sum(
            p[b] / p[top].sum() * _hand_swapped_loss(scene, quantizer, j, a, b) for b in top
        )
        assert float(losses[t]) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # its gradient moves probability towards the candidate with the lowest loss
    row, t = 6 * 2 + 1 + 1, 5 + 1  # x of object 2 (the bed)
    grad = jax.grad(lambda lp: _candidate_losses(lp, scene, quantizer)[0][t])(log_probs)
    top = np.argsort(-np.asarray(log_probs[row, :RESOLUTION]))[:3]
    scores = [_hand_swapped_loss(scene, quantizer, 2, 1, b) for b in top]
    assert int(top[np.argmin(np.asarray(grad[row])[top])]) == int(top[np.argmin(scores)])


def test_ergonomic_gradient_is_finite_and_matches_central_difference(swap_case):
    """With the real ergonomic loss: finite gradients that match a central difference."""
    scene, quantizer, log_probs = swap_case
    row = 6 * 2 + 1 + 1  # x of object 2 (the bed)
    best = int(np.argmax(np.asarray(log_probs[row, :RESOLUTION])))
    eps = 1e-5
    steps = (
        jnp.zeros((3, *log_probs.shape))
        .at[1, row, best + 1]
        .set(eps)
        .at[2, row, best + 1]
        .set(-eps)
    )

    def totals(lp):  # the three points as one batch: per-row gradients, one batched loss call
        scenes = jax.tree.map(lambda a: jnp.broadcast_to(a, (3, *a.shape)), scene)
        losses, valid = ergonomic_token_losses(lp, scenes, quantizer, vmapped_ergonomic_loss, 1.0)
        per_point = jnp.sum(jnp.where(valid, losses, 0), axis=1)
        return jnp.sum(per_point), per_point

    # one compile: the gradient at the point and the values at the two perturbed points
    grads, values = jax.jit(jax.grad(totals, has_aux=True))(log_probs[None] + steps)
    assert np.all(np.isfinite(np.asarray(grads)))
    central = float(values[1] - values[2]) / (2 * eps)
    assert abs(central) > 1e-6  # moving the bed changes the layout's ergonomic loss
    assert float(grads[0, row, best + 1]) == pytest.approx(central, rel=1e-4, abs=1e-8)


def test_linearised_loss_agrees_with_exact_to_first_order(swap_case):
    scene, quantizer, _ = swap_case
    # a sharp distribution on the true bins, then nudged by a fraction of a bin
    tokens = np.asarray(encode(scene, quantizer).tokens)
    logits = np.full((tokens.size - 1, 290), -30.0)
    logits[np.arange(tokens.size - 1), tokens[1:]] = 0.0
    logits[np.arange(tokens.size - 1), np.clip(tokens[1:] + 1, 0, 289)] = -1.0
    log_probs = jax.nn.log_softmax(jnp.asarray(logits), axis=-1)
    exact, valid = _exact_losses(log_probs, scene, quantizer)
    linear, _ = jax.jit(linearised_token_losses, static_argnums=(3, 4))(
        log_probs[None], _batch_of_one(scene), quantizer, batch_stand_in_loss, 1.0
    )
    linear = linear[0]
    base = float(stand_in_loss(scene))
    change = np.abs(np.asarray(exact) - base)[np.asarray(valid)]
    error = np.abs(np.asarray(exact) - np.asarray(linear))[np.asarray(valid)]
    assert change.max() > 1e-4  # the swaps do move the loss ...
    assert error.max() < 0.05 * change.max()  # ... and the expansion follows them closely


def _one_layout(data):
    return jax.tree.map(
        lambda a: a[:1].astype(jnp.float32) if a.dtype.kind == "f" else a[:1], data[0]
    )


def test_ablation_weights_follow_eq_5_11(data):
    one = _one_layout(data)
    quantizer = quantizer_from_scenes(one)
    params = init_params(CONFIG, jax.random.key(0))

    def constant(scenes):  # E(S) = 2 for every layout: β_T = 1 - 2/5, β_E = 2/5
        return jnp.asarray(2.0, scenes.x.dtype) + 0 * scenes.x[:, 1]

    def loss(p, s, train_config, flags=None):
        return layout_loss(
            p, s, None, config=CONFIG, train_config=train_config, quantizer=quantizer,
            ergonomic_fn=constant, with_ergonomic=True, variant_flags=flags,
        )  # fmt: skip

    # λ = 3 on β_E, E(S) = 2/4: β_T = 1 - 1/2, β_E = 3/2 (full) or 3 (loss_only)
    options, starred = dict(ergonomic_weight=3.0, loss_scale=4.0), ("loss_only", "full")

    @jax.jit
    def static_variants(p, s):  # the four configured variants in one compile
        out = {v: loss(p, s, TrainConfig(variant=v)) for v in VARIANTS}
        out.update({f"{v}*": loss(p, s, TrainConfig(variant=v, **options)) for v in starred})
        return out

    shared = jax.jit(lambda p, s, flags: loss(p, s, TrainConfig(), flags)[0])
    out = {v: float(value) for v, (value, _) in static_variants(params, one).items()}
    for variant in VARIANTS:  # one compiled loss for every variant: traced flags
        flags = jnp.asarray(VARIANTS[variant], jnp.float32)
        assert float(shared(params, one, flags)) == pytest.approx(out[variant], rel=1e-6)
    metrics = static_variants(params, one)["full"][1]
    ce, ergo = float(metrics["ce"]), float(metrics["ergo"])
    assert ergo == pytest.approx(2.0)
    assert out["baseline"] == pytest.approx(ce, rel=1e-6)
    assert out["weight_only"] == pytest.approx(0.6 * ce, rel=1e-6)
    assert out["loss_only"] == pytest.approx(ce + 2.0, rel=1e-6)
    assert out["full"] == pytest.approx(0.6 * ce + 0.4 * 2.0, rel=1e-6)
    assert out["loss_only*"] == pytest.approx(ce + 3 * 2.0, rel=1e-6)
    assert out["full*"] == pytest.approx(0.5 * ce + 1.5 * 2.0, rel=1e-6)


def test_data_loss_scale_is_the_quantile_of_the_training_set(data):
    scenes = data[0]  # 16 layouts in chunks of 6: the last chunk is padded
    reference = np.quantile(np.asarray(batch_stand_in_loss(scenes)), 0.9)
    scale = data_loss_scale(scenes, 0.9, batch_stand_in_loss, batch_size=6)
    assert scale == pytest.approx(reference, rel=1e-6)
    with pytest.raises(RangeError, match="higher loss_scale_quantile"):
        data_loss_scale(scenes, 0.5, lambda s: 0 * s.x[:, 0], batch_size=6)
    with pytest.raises(RangeError, match="loss_scale_quantile"):
        TrainConfig(loss_scale_quantile=0.0)
    with pytest.raises(RangeError, match="ergonomic_weight"):
        TrainConfig(ergonomic_weight=-1.0)


def test_ergonomic_term_reaches_the_parameters():
    """With β_E > 0 the parameter gradient differs from the cross-entropy-only one (real E)."""
    scenes = _batch_of_one(_small_scene(jnp.float32))  # 8 slots: a short compile
    quantizer = Quantizer(
        jnp.asarray([-2.5, -2.5, 0.0, 0.0], jnp.float32),
        jnp.asarray([2.5, 2.5, 4.0, 4.0], jnp.float32),
    )
    params = init_params(CONFIG, jax.random.key(0))
    train_config = TrainConfig(ergonomic_mode="linear")

    @jax.jit
    def gradient(flags):
        return jax.grad(
            lambda p: layout_loss(
                p,
                scenes,
                None,
                config=CONFIG,
                train_config=train_config,
                quantizer=quantizer,
                ergonomic_fn=vmapped_ergonomic_loss,
                variant_flags=flags,
            )[0]  # fmt: skip
        )(params)

    ce_only = jax.tree.leaves(gradient(jnp.asarray(VARIANTS["baseline"], jnp.float32)))
    with_ergo = jax.tree.leaves(gradient(jnp.asarray(VARIANTS["loss_only"], jnp.float32)))
    norm = math.sqrt(sum(float(jnp.sum(g**2)) for g in ce_only))
    change = math.sqrt(
        sum(float(jnp.sum((g - h) ** 2)) for g, h in zip(ce_only, with_ergo, strict=True))
    )
    assert np.isfinite(change)
    assert change > 1e-5 * norm  # float32 rounding of the step is ~1e-7 of the norm


def test_loss_decreases_on_a_tiny_batch(data):
    scenes = data[0]
    scenes = jax.tree.map(
        lambda a: a[:8].astype(jnp.float32) if a.dtype.kind == "f" else a[:8], scenes
    )
    quantizer = quantizer_from_scenes(scenes)
    fast = TrainConfig(
        variant="full", epochs=40, warmup_epochs=1, batch_size=8, learning_rate=3e-3,
        ergonomic_mode="linear",
    )  # fmt: skip
    params = init_params(CONFIG, jax.random.key(0))
    state = TrainState(params, make_optimizer(fast, 1).init(params))
    losses = []
    for step in range(40):
        state, metrics = train_step(
            state, scenes, jax.random.key(step), CONFIG, fast, 1, quantizer, batch_stand_in_loss
        )
        losses.append(float(metrics["ce"]))
    assert np.mean(losses[-5:]) < 0.75 * np.mean(losses[:3])


def _train(data, directory, **kwargs):
    return train(
        *data, config=CONFIG, train_config=TRAIN_CONFIG, checkpoint_dir=directory,
        ergonomic_fn=batch_stand_in_loss, progress=False, **kwargs,
    )  # fmt: skip


class _Killed(Exception):
    pass


def _kill_after_first_epoch(epoch, record):
    if epoch == 1:
        raise _Killed


def test_killed_run_resumes_to_the_identical_state(data, tmp_path):
    straight = _train(data, tmp_path / "straight")
    with pytest.raises(_Killed):
        _train(data, tmp_path / "killed", callback=_kill_after_first_epoch)
    resumed = _train(data, tmp_path / "killed")
    for a, b in zip(jax.tree.leaves(straight.state), jax.tree.leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert resumed.history == straight.history
    best = load_model(tmp_path / "killed" / "best.msgpack")
    epoch = min(straight.history, key=lambda r: r["val_ce"])["epoch"]
    assert epoch in (1, 2)
    for a, b in zip(
        jax.tree.leaves(best.params), jax.tree.leaves(straight.model.params), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not list((tmp_path / "killed").glob("*.tmp"))  # no leftovers of the atomic writes
    _, saved = load_checkpoint(
        tmp_path / "killed" / "last.msgpack", {"state": straight.state, "best": best.params}
    )
    scale = data_loss_scale(data[0], 0.9, batch_stand_in_loss, batch_size=8)
    assert saved["train_config"]["loss_scale"] == pytest.approx(scale, rel=1e-5)  # resolved


def test_corrupt_or_mismatched_checkpoint_raises_and_keeps_the_file(data, tmp_path):
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "last.msgpack").write_bytes(b"\x93not a checkpoint")
    with pytest.raises(FileFormatError, match="corrupt"):
        _train(data, corrupt)
    assert (corrupt / "last.msgpack").read_bytes() == b"\x93not a checkpoint"
    assert not (corrupt / "best.msgpack").exists()

    other = tmp_path / "other"
    payload = {"params": {"w": np.zeros(3, np.float32)}}
    save_checkpoint(other / "last.msgpack", payload, {"config": {}})
    before = (other / "last.msgpack").read_bytes()
    with pytest.raises(FileFormatError, match="does not match"):
        _train(data, other)
    assert (other / "last.msgpack").read_bytes() == before

    truncated = tmp_path / "truncated.msgpack"
    save_checkpoint(truncated, payload, {})
    truncated.write_bytes(truncated.read_bytes()[:-7])
    with pytest.raises(FileFormatError):
        load_model(truncated)


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "state.msgpack"
    save_checkpoint(path, {"a": np.ones(2)}, {"v": 1})
    before = path.read_bytes()

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"a": np.zeros(2)}, {"v": 2})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["state.msgpack"]


def test_model_file_round_trip(tmp_path):
    params = init_params(CONFIG, jax.random.key(4))
    quantizer = Quantizer(
        jnp.asarray([-3.0, -3.0, 0.1, 0.1], jnp.float32),
        jnp.asarray([3.0, 3.0, 6.0, 5.0], jnp.float32),
    )
    model = LayoutModel(params, quantizer, CONFIG, N, "bedroom")
    for dtype, tol in ((np.float32, 0.0), (np.float16, 1e-3)):
        path = save_model(tmp_path / f"m_{np.dtype(dtype).name}.msgpack", model, param_dtype=dtype)
        back = load_model(path)
        assert back.config == CONFIG and back.max_objects == N and back.room_type == "bedroom"
        np.testing.assert_array_equal(back.quantizer.high, quantizer.high)
        for a, b in zip(jax.tree.leaves(back.params), jax.tree.leaves(params), strict=True):
            assert a.dtype == jnp.float32
            np.testing.assert_allclose(a, b, atol=tol * (1 + float(jnp.abs(b).max())))
    header = json.loads(json.dumps({"config": {"n_layers": 1}}))
    save_checkpoint(tmp_path / "bad.msgpack", {"x": np.zeros(1)}, header)
    with pytest.raises(FileFormatError, match="incomplete model header"):
        load_model(tmp_path / "bad.msgpack")


_DATA_PARALLEL = textwrap.dedent(
    """
    import json
    import jax, jax.numpy as jnp, numpy as np
    from ergojax.layout.data import synthetic_dataset
    from ergojax.layout.model import init_params, preset
    from ergojax.layout.tokens import quantizer_from_scenes, sequence_length
    from ergojax.layout.train import TrainConfig, TrainState, data_sharding, make_optimizer
    from ergojax.layout.train import train_step

    def stand_in_loss(scene):
        real = scene.mask.at[0].set(False)
        terms = (scene.x - scene.x[0]) ** 2 + jnp.cos(scene.orientation) + 0.1 * scene.depth**2
        return jnp.sum(jnp.where(real, terms, 0)) / jnp.maximum(jnp.sum(real), 1)

    batch_loss = jax.vmap(stand_in_loss)
    assert len(jax.devices()) == 4
    scenes = synthetic_dataset("bedroom", 4, 0.3, jax.random.key(5), max_objects=16).scenes
    quantizer = quantizer_from_scenes(scenes)
    config = preset("tiny", max_length=sequence_length(16) - 1)
    train_config = TrainConfig(
        variant="full", epochs=2, warmup_epochs=1, batch_size=4, ergonomic_mode="linear"
    )
    params = init_params(config, jax.random.key(0))
    results = []
    for devices in (jax.devices()[:1], jax.devices()):
        batch, replicated = data_sharding(devices)
        state = TrainState(params, make_optimizer(train_config, 1).init(params))
        state = jax.device_put(state, replicated)
        sharded = jax.device_put(scenes, batch)
        new, metrics = train_step(state, sharded, jax.random.key(1), config, train_config, 1,
                                  jax.device_put(quantizer, replicated), batch_loss)
        results.append((new, metrics, len(sharded.x.sharding.device_set)))
    (one, m1, d1), (four, m4, d4) = results
    pairs = zip(jax.tree.leaves(one.params), jax.tree.leaves(four.params))
    diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in pairs)
    loss = [float(m1["loss"]), float(m4["loss"])]
    print(json.dumps({"devices": [d1, d4], "param_diff": diff, "loss": loss}))
    """
)


def test_four_device_data_parallel_step_equals_single_device():
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
    }
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run(
        [sys.executable, "-c", _DATA_PARALLEL],
        env=env,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == [1, 4]
    assert result["loss"][0] == pytest.approx(result["loss"][1], rel=1e-5)
    assert result["param_diff"] < 1e-6
