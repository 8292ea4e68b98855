"""Training the layout transformer with the ergonomic loss (sec. 5.3.2, 5.3.3, 5.4.1).

The loss of eq. 5.11, ``β_T L_T + β_E L_E``: ``L_T`` is the cross-entropy of the teacher-forced
next-token predictions and ``L_E`` the ergonomic loss of eq. 5.10. For every predicted attribute
token (orientation, x, y, width, depth of every object after the room) the Gaussian-window
expectation around the most likely bin replaces that one attribute in the ground-truth layout and
the whole layout is scored by ``batch_ergonomic_loss``. All ``5 (N-1)`` swapped layouts of
every sample of a batch are scored as one batch inside the jitted step; the thesis, scoring them
one by one, needed 9.5× the time of a cross-entropy-only epoch.

The four variants of sec. 5.4.1 are configuration values (``TrainConfig.variant``):

=============  =================  ==============
variant        β_T                β_E
=============  =================  ==============
baseline       1                  0
weight_only    1 − E(S)           0
loss_only      1                  1
full           1 − E(S)           E(S)
=============  =================  ==============

``E(S)`` is the ground truth's ergonomic loss divided by ``TrainConfig.loss_scale`` and clipped to
[0, 1]: after the log re-scaling of eq. 5.6 a cost lies in [0, 5], so dividing by 5 makes β_T and
β_E the convex weights the thesis intends.

Options beyond the thesis (all off by default, i.e. thesis-faithful):

* ``loss_scale_quantile``: divide by that quantile of the training set's E instead of 5 (the
  resolved scale is stored with the run's settings), so that E(S) spans [0, 1] over the data.
  On synthetic bedrooms at flaw rate 0.5 E runs from 0.01 to 4.2 (95 % quantile 3.3): E(S)/5
  spans [0, 0.83], and the β_T-weighted data has mean E 1.31 instead of 1.61 (1.03 with the 95 %
  quantile).
* ``ergonomic_weight``: a factor λ on β_E.
* ``ergonomic_mode="candidates"``: L_E is the expected E over each token's
  ``ergonomic_candidates`` most probable values (:func:`candidate_token_losses`) instead of E at
  eq. 5.10's window expectation.

Why the last one: eq. 5.10's v̄ stays within a bin or two of the arg-max, so L_E can only nudge a
value by a few centimetres, and its parameter gradient is tiny beside the cross-entropy's: 4.6e-4 of
it on the shipped bedroom model (2.1e-3 with σ = 4 bins). A larger λ does not help: at λ = 1000 the
samples get worse (they leave the room). The candidates' expectation has a gradient 0.16 of the
cross-entropy's at λ = 1 (8 candidates, 16 tokens per layout), and it moves probability between a
token's likely values however far apart they are. Measured with ``experiments/layout_ablation.py``
(``small`` preset, 12 epochs, 4000 synthetic bedrooms at flaw rate 0.5, seeds 0, 1 and 2; samples
without the sampler's checks; mean E against the data's, per seed): baseline −2.5 / +3.6 / +4.5 %,
weight-only −13.6 / −7.6 / −10.5 %; with eq. 5.10 loss-only −3.3 / +3.4 / +8.4 % and full
−14.4 / −7.3 / −11.1 %, i.e. L_E has no effect and full is weight-only; with the candidates
loss-only −19.0 / −23.4 / −18.2 % and full −19.6 / −9.0 / −15.7 % (category KL 0.035-0.086, the
baseline's 0.044-0.067). Full trails loss-only because its β_E = E(S)
averages 0.32: on seed 1, λ = 3 gives full −19.7 % and ``loss_scale_quantile=0.95`` −18.3 %, so
the sample weighting adds nothing measurable on top of the candidates' L_E. With the sampler's
checks on, every variant's samples are 36-46 % below the data; loss-only with the candidates is
then below the baseline on every seed (0.870 / 0.935 / 0.884 against 0.876 / 0.989 / 0.966) and the
lowest on average, though not on seed 0 (eq. 5.10's full 0.852, weight-only 0.862). Neither a
larger λ nor longer training puts full first: at λ = 3 full is −15.9 / −19.7 / −15.2 % without
the checks (0.938 and 0.961 with them on seeds 0 and 2, category KL up to 0.094), and trained
for 30 epochs instead of 12 (seed 0) the variants rank loss-only −27.8 %, full −25.1 %,
weight-only −20.7 %, baseline −5.9 % without the checks and 0.737, 0.764, 0.768, 0.779 with
them: every model improves with training, in the same order. Fewer flawed layouts widen the gap:
at flaw rate 0.2 (data E 0.912, seed 0) loss-only is −14.5 % and full +3.3 % (with the checks
−28.0 and −21.0 %). Full's β_E puts L_E on the bad layouts, and there each token but the flawed
object's hardly moves a softmax-normalised cost, so its candidates all score alike.
"""

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Bool, Float, Int, PRNGKeyArray
from tqdm.auto import tqdm

from ergojax.errors import FileFormatError, NameLookupError, RangeError, ShapeError
from ergojax.layout.checkpoint import load_checkpoint, model_metadata, save_checkpoint, save_model
from ergojax.layout.costs import batch_ergonomic_loss
from ergojax.layout.data import LayoutDataset
from ergojax.layout.model import LayoutModel, LayoutTransformer, TransformerConfig, init_params
from ergojax.layout.scene import Scene
from ergojax.layout.tokens import (
    CATEGORY_OFFSET,
    RESOLUTION,
    STOP,
    TUPLE,
    Quantizer,
    decode,
    dihedral_transform,
    encode,
    quantizer_from_scenes,
    sequence_length,
)

ERGONOMIC_MODES = ("exact", "linear", "candidates")

VARIANTS: dict[str, tuple[bool, bool]] = {
    # name: (weight the cross-entropy by 1 - E(S), add the ergonomic term)
    "baseline": (False, False),
    "weight_only": (True, False),
    "loss_only": (False, True),
    "full": (True, True),
}

BatchErgonomicFn = Callable[[Scene], Float[Array, " B"]]  # scores [B, N] scenes, not vmapped


class TrainConfig(eqx.Module):
    """Settings of :func:`train` (sec. 5.3.3, "Training"; all static).

    Attributes:
        variant: ``"baseline"``, ``"weight_only"``, ``"loss_only"`` or ``"full"`` (sec. 5.4.1).
        epochs: passes over the training set.
        batch_size: layouts per step (split over the devices).
        learning_rate: peak AdamW learning rate.
        warmup_epochs: epochs of linear warm-up, followed by linear decay to 0.
        weight_decay: AdamW decoupled weight decay.
        clip_norm: global gradient-norm clipping threshold.
        sigma: width of the Gaussian window of eq. 5.10, in bins (the thesis: 1, i.e. 1/r of
            the range). The window then spans about ±2 bins, so v̄ moves by at most a bin or
            two from the arg-max and L_E's gradient is small beside the cross-entropy's; a wider
            window lets L_E pull on probability mass further away.
        loss_scale: divisor mapping E(S) to the weight range [0, 1] (the thesis: costs lie in
            [0, 5]).
        loss_scale_quantile: if set, :func:`train` replaces ``loss_scale`` by this quantile of
            the training set's ergonomic losses (:func:`data_loss_scale`), so that E(S) spans
            [0, 1] over the data (not in the thesis; ``None`` keeps ``loss_scale``).
        ergonomic_weight: factor λ on β_E (the thesis: 1), to give L_E a gradient comparable
            to the cross-entropy's.
        augment: random mirroring, 90° turns and permutation of the free objects.
        seed: seed of initialisation, shuffling, augmentation and dropout.
        ergonomic_tokens: score this many randomly drawn attribute tokens per layout and step
            (an unbiased estimate of L_E's mean) instead of all ``5 (N - 1)``; ``None`` scores
            all of them, as eq. 5.10 states.
        ergonomic_mode: ``"exact"`` scores every swapped layout (eq. 5.10); ``"linear"``
            replaces each swapped layout's loss by its first-order expansion around the ground
            truth, ``E(S) + ∂E/∂v (v̄ − v)``: one gradient of E per layout serves all its tokens
            (the same gradient to first order, for the cost of one evaluation);
            ``"candidates"`` replaces eq. 5.10 by the expected E over each token's
            ``ergonomic_candidates`` most probable values (:func:`candidate_token_losses`; not
            the thesis' L_E, but its "straight-forward solution" made affordable). ``sigma``
            does not enter it.
        ergonomic_candidates: values per token scored in the ``"candidates"`` mode.
    """

    variant: str = eqx.field(static=True, default="full")
    epochs: int = eqx.field(static=True, default=150)
    batch_size: int = eqx.field(static=True, default=64)
    learning_rate: float = eqx.field(static=True, default=1e-4)
    warmup_epochs: int = eqx.field(static=True, default=10)
    weight_decay: float = eqx.field(static=True, default=0.01)
    clip_norm: float = eqx.field(static=True, default=1.0)
    sigma: float = eqx.field(static=True, default=1.0)
    loss_scale: float = eqx.field(static=True, default=5.0)
    augment: bool = eqx.field(static=True, default=True)
    seed: int = eqx.field(static=True, default=0)
    ergonomic_tokens: int | None = eqx.field(static=True, default=None)
    ergonomic_mode: str = eqx.field(static=True, default="exact")
    ergonomic_candidates: int = eqx.field(static=True, default=8)
    loss_scale_quantile: float | None = eqx.field(static=True, default=None)
    ergonomic_weight: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        if self.variant not in VARIANTS:
            raise NameLookupError(
                f"unknown variant {self.variant!r}; choose one of {sorted(VARIANTS)}"
            )
        if self.epochs < 1 or self.batch_size < 1:
            raise RangeError("epochs and batch_size must be at least 1")
        if not 0 <= self.warmup_epochs < self.epochs:
            raise RangeError(
                f"warmup_epochs ({self.warmup_epochs}) must lie in [0, epochs={self.epochs})"
            )
        if self.ergonomic_mode not in ERGONOMIC_MODES:
            raise NameLookupError(
                f"unknown ergonomic_mode {self.ergonomic_mode!r}; use one of {ERGONOMIC_MODES}"
            )
        if not 1 <= self.ergonomic_candidates <= RESOLUTION:
            raise RangeError(
                f"ergonomic_candidates must lie in [1, {RESOLUTION}], "
                f"got {self.ergonomic_candidates}"
            )
        if self.sigma <= 0 or self.loss_scale <= 0 or self.learning_rate <= 0:
            raise RangeError("sigma, loss_scale and learning_rate must be positive")
        if self.loss_scale_quantile is not None and not 0 < self.loss_scale_quantile <= 1:
            raise RangeError(
                f"loss_scale_quantile must lie in (0, 1] or be None, got {self.loss_scale_quantile}"
            )
        if self.ergonomic_weight < 0:
            raise RangeError(f"ergonomic_weight must be >= 0, got {self.ergonomic_weight}")


class TrainState(NamedTuple):
    """What a training step updates."""

    params: dict  # Flax parameters of LayoutTransformer
    opt_state: optax.OptState  # AdamW moments and the step count


class TrainResult(NamedTuple):
    """Outcome of :func:`train`."""

    model: LayoutModel  # parameters of the epoch with the lowest validation loss
    history: list[dict]  # per epoch: train/validation cross-entropy and ergonomic loss
    state: TrainState  # the final (last-epoch) state


def make_optimizer(train_config: TrainConfig, steps_per_epoch: int) -> optax.GradientTransformation:
    """Gradient clipping + AdamW with linear warm-up and linear decay (sec. 5.3.3)."""
    warmup = train_config.warmup_epochs * steps_per_epoch
    total = train_config.epochs * steps_per_epoch
    schedule = optax.join_schedules(
        [
            optax.linear_schedule(0.0, train_config.learning_rate, max(warmup, 1)),
            optax.linear_schedule(train_config.learning_rate, 0.0, max(total - warmup, 1)),
        ],
        [warmup],
    )
    return optax.chain(
        optax.clip_by_global_norm(train_config.clip_norm),
        optax.adamw(schedule, weight_decay=train_config.weight_decay),
    )


def target_log_probs(logits: Float[Array, "*B T V"], target_attributes: Int[Array, "*B T"]):
    """Log-probabilities restricted to the tokens a slot can hold.

    A category slot (attribute id 1) holds a category or ``STOP``; a value slot (2..6) holds a
    bin. Restricting the softmax to the valid tokens is what sampling does too.
    """
    vocab = jnp.arange(logits.shape[-1], dtype=jnp.int32)
    is_category_slot = (target_attributes == 1)[..., None]
    category_ok = (vocab >= CATEGORY_OFFSET) & (vocab <= STOP)
    value_ok = vocab < RESOLUTION
    shape = (1,) * (logits.ndim - 1) + (-1,)
    ok = jnp.where(is_category_slot, category_ok.reshape(shape), value_ok.reshape(shape))
    return jax.nn.log_softmax(jnp.where(ok, logits, -1e9), axis=-1)


def window_expectation(
    value_log_probs: Float[Array, "*B r"], sigma: float, circular: Bool[Array, "*B"]
) -> Float[Array, "*B"]:
    """The Gaussian-window expected bin v̄ of eq. 5.10.

    ``v̄ = Σ_j N(v_j | v̂, σ) P(v_j) v_j / Σ_j N(v_j | v̂, σ) P(v_j)`` with ``v̂`` the most likely
    bin. Circular attributes (orientation) measure bin offsets around the circle.

    Args:
        value_log_probs: log-probabilities over the r bins.
        sigma: window width in bins.
        circular: whether each attribute wraps around (orientation).

    Returns:
        The expected bin, a differentiable function of the probabilities.
    """
    r = value_log_probs.shape[-1]
    best = jnp.argmax(value_log_probs, axis=-1)
    bins = jnp.arange(r, dtype=value_log_probs.dtype).reshape((1,) * best.ndim + (r,))
    offset = bins - best[..., None].astype(value_log_probs.dtype)
    wrapped = jnp.mod(offset + r / 2, r) - r / 2
    offset = jnp.where(circular[..., None], wrapped, offset)
    weights = jax.nn.softmax(value_log_probs - 0.5 * (offset / sigma) ** 2, axis=-1)
    return best.astype(value_log_probs.dtype) + jnp.sum(weights * offset, axis=-1)


def _attribute_array(scenes: Scene) -> Float[Array, "*B N 5"]:
    return jnp.stack([scenes.orientation, scenes.x, scenes.y, scenes.width, scenes.depth], -1)


def _with_attributes(scenes: Scene, values: Float[Array, "*B N 5"]) -> Scene:
    return eqx.tree_at(
        lambda s: (s.orientation, s.x, s.y, s.width, s.depth),
        scenes,
        tuple(values[..., i] for i in range(5)),
    )


def ergonomic_token_losses(
    log_probs: Float[Array, "B T V"],
    scenes: Scene,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn,
    sigma: float,
    token_ids: Int[Array, "B K"] | None = None,
) -> tuple[Float[Array, "B K"], Bool[Array, "B K"]]:
    """Ergonomic loss of eq. 5.10 for predicted attribute tokens of a batch, in one call.

    Token ``t`` is attribute ``a = t % 5`` (orientation, x, y, width, depth) of object
    ``j = 1 + t // 5``; its window expectation replaces that one attribute of the ground truth,
    and the whole swapped layout is scored. The ``B K`` swapped layouts go to ``ergonomic_fn``
    as one batch.

    Args:
        log_probs: teacher-forced next-token log-probabilities of the sequences (row ``p``
            predicts token ``p + 1``), from :func:`target_log_probs`.
        scenes: the ground-truth layouts the tokens encode [B, N], in token order (slot 0 the
            room).
        quantizer: the token quantiser.
        ergonomic_fn: scores a batch of scenes (``batch_ergonomic_loss``; not vmapped).
        sigma: Gaussian window width in bins.
        token_ids: which of the ``5 (N - 1)`` attribute tokens to score (default all).

    Returns:
        ``(losses, valid)`` [B, K]: the swapped layouts' ergonomic losses, and which tokens
        belong to real objects.
    """
    objects, attributes, expected, valid = _expected_attributes(
        log_probs, scenes, quantizer, sigma, token_ids
    )
    losses = _swapped_losses(scenes, objects, attributes, expected[..., None], ergonomic_fn)
    return losses[..., 0], valid


def candidate_token_losses(
    log_probs: Float[Array, "B T V"],
    scenes: Scene,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn,
    candidates: int,
    token_ids: Int[Array, "B K"] | None = None,
) -> tuple[Float[Array, "B K"], Bool[Array, "B K"]]:
    """The expected ergonomic loss of each predicted attribute token over its likeliest values.

    Sec. 5.3.2's "straight-forward solution", ``Σ_j E(s_<i, v_j, s_>i) P(s_i = v_j)``, taken
    over the ``candidates`` most probable bins of the token (probabilities renormalised over
    them) instead of all r: ``B K candidates`` swapped layouts, scored as one batch. Its
    gradient moves probability from likely values with a high E to likely values with a low
    one, however far apart they are; eq. 5.10's window can only shift the expected value by a
    bin or two (on the shipped bedroom model its parameter gradient is 4.6e-4 of the
    cross-entropy's, this one's 0.16 with 8 candidates and 16 tokens per layout).

    Args:
        log_probs, scenes, quantizer, ergonomic_fn, token_ids: as for
            :func:`ergonomic_token_losses`.
        candidates: how many of each token's most probable bins to score.

    Returns:
        ``(losses, valid)`` [B, K]: the expected losses, and which tokens belong to real
        objects.
    """
    objects, attributes, predicted, valid = _token_log_probs(log_probs, scenes, token_ids)
    top_log_probs, top_bins = jax.lax.top_k(predicted, candidates)  # [B, K, C]
    values = _attribute_values(quantizer, top_bins, attributes)
    losses = jax.lax.stop_gradient(
        _swapped_losses(scenes, objects, attributes, values, ergonomic_fn)
    )
    return jnp.sum(jax.nn.softmax(top_log_probs, axis=-1) * losses, axis=-1), valid


def _swapped_losses(scenes, objects, attributes, values, ergonomic_fn):
    """E of every ground truth with one attribute swapped: token (b, k) takes values[b, k, c]."""
    base = _attribute_array(scenes)  # [B, N, 5]
    batch, count, choices = values.shape
    n = base.shape[1]
    slot_ids = jnp.arange(n, dtype=objects.dtype)[None, None, None, :, None]
    attribute_ids_ = jnp.arange(5, dtype=attributes.dtype)[None, None, None, None, :]
    swap = (slot_ids == objects[..., None, None, None]) & (
        attribute_ids_ == attributes[..., None, None, None]
    )
    values = jnp.where(swap, values.astype(base.dtype)[..., None, None], base[:, None, None])
    swapped = jax.tree.map(lambda a: jnp.repeat(a, count * choices, axis=0), scenes)
    swapped = _with_attributes(swapped, values.reshape(batch * count * choices, n, 5))
    return ergonomic_fn(swapped).reshape(batch, count, choices)


def linearised_token_losses(
    log_probs: Float[Array, "B T V"],
    scenes: Scene,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn,
    sigma: float,
    token_ids: Int[Array, "B K"] | None = None,
) -> tuple[Float[Array, "B K"], Bool[Array, "B K"]]:
    """First-order version of :func:`ergonomic_token_losses`: ``E(S) + ∂E/∂v (v̄ − v)``.

    One value and gradient of the ergonomic loss at each ground truth serve all its tokens; the
    gradient with respect to the network equals the exact one up to terms of order
    ``(v̄ − v)²``. Orientation differences are taken around the circle.
    """
    objects, attributes, expected, valid = _expected_attributes(
        log_probs, scenes, quantizer, sigma, token_ids
    )
    base = _attribute_array(scenes)

    def total(values):
        losses = ergonomic_fn(_with_attributes(scenes, values))
        return jnp.sum(losses), losses

    slope, value = jax.grad(total, has_aux=True)(base)  # scenes are independent: per-scene slopes
    value, slope = jax.lax.stop_gradient((value, slope))
    flat = objects * 5 + attributes
    truth = jnp.take_along_axis(base.reshape(base.shape[0], -1), flat, axis=1)
    slope = jnp.take_along_axis(slope.reshape(slope.shape[0], -1), flat, axis=1)
    delta = expected.astype(base.dtype) - truth
    delta = jnp.where(attributes == 0, jnp.mod(delta + math.pi, 2 * math.pi) - math.pi, delta)
    return value[:, None] + slope * delta, valid


def _token_log_probs(log_probs, scenes, token_ids):
    """Objects, attributes, bin log-probabilities [B, K, r] and validity [B, K] of the tokens."""
    batch, n = scenes.x.shape
    if token_ids is None:
        token_ids = jnp.broadcast_to(jnp.arange(5 * (n - 1), dtype=jnp.int32), (batch, 5 * (n - 1)))
    objects, attributes = 1 + token_ids // 5, token_ids % 5
    rows = TUPLE * objects + attributes + 1
    predicted = jnp.take_along_axis(log_probs[..., :RESOLUTION], rows[..., None], axis=1)
    return objects, attributes, predicted, jnp.take_along_axis(scenes.mask, objects, axis=1)


def _attribute_values(quantizer, bins, attributes):
    """Each token's own attribute value of (possibly fractional) bins [B, K, ...]."""
    # from_bins maps bins column-wise (orientation, x, ...): take each token's own column
    values = quantizer.from_bins(jnp.broadcast_to(bins[..., None], (*bins.shape, 5)))
    index = attributes.reshape(attributes.shape + (1,) * (bins.ndim - attributes.ndim + 1))
    return jnp.take_along_axis(values, index, axis=-1)[..., 0]


def _expected_attributes(log_probs, scenes, quantizer, sigma, token_ids):
    """Objects, attributes, window-expected values (eq. 5.10) and validity [B, K] of the tokens."""
    objects, attributes, predicted, valid = _token_log_probs(log_probs, scenes, token_ids)
    expected_bins = window_expectation(predicted, sigma, attributes == 0)
    return objects, attributes, _attribute_values(quantizer, expected_bins, attributes), valid


def _prepare(scene: Scene, quantizer: Quantizer, key: PRNGKeyArray | None):
    """Augment (if keyed), tokenize, and the quantised ground truth in token order."""
    if key is not None:
        k_mirror, k_turn, k_order = jax.random.split(key, 3)
        scene = dihedral_transform(
            scene,
            jax.random.bernoulli(k_mirror),
            jax.random.randint(k_turn, (), 0, 4, dtype=jnp.int32),
        )
    else:
        k_order = None
    tokens = encode(scene, quantizer, k_order)
    quantised = decode(tokens.tokens, quantizer, scene.x.shape[0])
    quantised = eqx.tree_at(
        lambda s: (s.floor, s.floor_mask, s.floor_map),
        jax.tree.map(lambda a, b: a.astype(b.dtype), quantised, scene),
        (scene.floor, scene.floor_mask, scene.floor_map),
    )
    return tokens, quantised


def layout_loss(
    params: dict,
    scenes: Scene,
    key: PRNGKeyArray | None,
    *,
    config: TransformerConfig,
    train_config: TrainConfig,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn = batch_ergonomic_loss,
    with_ergonomic: bool | None = None,
    variant_flags: Float[Array, " 2"] | None = None,
) -> tuple[Float[Array, ""], dict]:
    """The loss of eq. 5.11 on a batch of layouts.

    Args:
        params: network parameters.
        scenes: a batch of ground-truth scenes [B, N] (float32).
        key: augmentation and dropout key; ``None`` evaluates without augmentation or dropout.
        config: network configuration.
        train_config: the variant and the window width.
        quantizer: token quantiser.
        ergonomic_fn: scores a batch of scenes [B, N] -> [B] (default ``batch_ergonomic_loss``;
            it is called on whole batches, never vmapped).
        with_ergonomic: compute ``L_E`` (default: when the variant uses it).
        variant_flags: traced ``(weighting, ergonomic term)`` flags (1 or 0) that replace
            ``train_config.variant``: ``E(S)`` and ``L_E`` are then always computed, so all four
            variants share one compiled step (the ablation).

    Returns:
        ``(loss, metrics)`` with metrics ``ce`` (mean cross-entropy per token), ``ergo`` (mean
        L_E, when computed) and ``gt_ergo`` (mean E of the ground truth, when weighting).
    """
    if variant_flags is None:
        weighting, ergonomic_term = VARIANTS[train_config.variant]
        with_ergonomic = ergonomic_term if with_ergonomic is None else with_ergonomic
    else:
        weighting, ergonomic_term = variant_flags[0], variant_flags[1]
        with_ergonomic = True
    batch = scenes.x.shape[0]
    if key is None:
        tokens, truth = jax.vmap(lambda s: _prepare(s, quantizer, None))(scenes)
        dropout_key = None
    else:
        augment_key, dropout_key = jax.random.split(key)
        keys = jax.random.split(augment_key, batch)
        if not train_config.augment:
            keys = None
        tokens, truth = jax.vmap(
            lambda s, k: _prepare(s, quantizer, k), in_axes=(0, None if keys is None else 0)
        )(scenes, keys)
    logits = LayoutTransformer(config).apply(
        {"params": params},
        tokens.tokens[:, :-1],
        tokens.positions[:, :-1],
        tokens.attributes[:, :-1],
        floor_map=truth.floor_map if config.floor_encoder else None,
        train=dropout_key is not None,
        rngs=None if dropout_key is None else {"dropout": dropout_key},
    )
    log_probs = target_log_probs(logits, tokens.attributes[:, 1:])
    targets = tokens.tokens[:, 1:]
    target_mask = tokens.mask[:, 1:]
    if config.floor_encoder:  # the room's attributes are given by the floor map
        target_mask = target_mask & (
            (tokens.positions[:, 1:] < 2) | (tokens.positions[:, 1:] > TUPLE)
        )
    nll = -jnp.take_along_axis(log_probs, targets[..., None], axis=-1)[..., 0]
    token_count = jnp.maximum(jnp.sum(target_mask, axis=1), 1).astype(nll.dtype)
    ce = jnp.sum(jnp.where(target_mask, nll, 0), axis=1) / token_count  # L_T per layout

    metrics = {"ce": jnp.mean(ce)}
    if variant_flags is not None or weighting:
        gt_ergo = jax.lax.stop_gradient(ergonomic_fn(truth)).astype(ce.dtype)
        quality = jnp.clip(gt_ergo / train_config.loss_scale, 0.0, 1.0)  # E(S)
        weighted = jnp.asarray(weighting, ce.dtype) > 0
        beta_t = jnp.where(weighted, 1.0 - quality, 1.0)
        beta_e = jnp.where(weighted, quality, 1.0) * jnp.asarray(ergonomic_term, ce.dtype)
        beta_e = beta_e * train_config.ergonomic_weight
        metrics["gt_ergo"] = jnp.mean(gt_ergo)
    else:
        beta_t = jnp.ones_like(ce)
        beta_e = jnp.full_like(ce, train_config.ergonomic_weight)
    loss = jnp.mean(beta_t * ce)
    if with_ergonomic:
        token_key = jax.random.key(0) if key is None else jax.random.fold_in(key, 1)
        ids = _token_subset(token_key, truth.mask, train_config.ergonomic_tokens)
        mode = train_config.ergonomic_mode
        if mode == "candidates":
            losses, valid = candidate_token_losses(
                log_probs, truth, quantizer, ergonomic_fn, train_config.ergonomic_candidates, ids
            )
        else:
            token_losses = ergonomic_token_losses if mode == "exact" else linearised_token_losses
            losses, valid = token_losses(
                log_probs, truth, quantizer, ergonomic_fn, train_config.sigma, ids
            )
        count = jnp.maximum(jnp.sum(valid, axis=1), 1).astype(ce.dtype)
        ergo = jnp.sum(jnp.where(valid, losses, 0), axis=1).astype(ce.dtype) / count  # L_E
        metrics["ergo"] = jnp.mean(ergo)
        if variant_flags is not None or ergonomic_term:
            loss = loss + jnp.mean(beta_e * ergo)
    return loss, metrics


def _token_subset(key, mask: Bool[Array, "B N"], count: int | None) -> Int[Array, "B K"]:
    """Attribute tokens to score per layout: all, or ``count`` drawn among the real objects'."""
    batch, n = mask.shape
    every = jnp.arange(5 * (n - 1), dtype=jnp.int32)
    if count is None or count >= every.shape[0]:
        return jnp.broadcast_to(every, (batch, every.shape[0]))
    real = jnp.repeat(mask[:, 1:], 5, axis=1)
    score = jax.random.uniform(key, real.shape) + jnp.where(real, 0.0, 2.0)
    return jnp.argsort(score, axis=1)[:, :count].astype(jnp.int32)


@eqx.filter_jit
def train_step(
    state: TrainState,
    scenes: Scene,
    key: PRNGKeyArray,
    config: TransformerConfig,
    train_config: TrainConfig,
    steps_per_epoch: int,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn = batch_ergonomic_loss,
    variant_flags: Float[Array, " 2"] | None = None,
) -> tuple[TrainState, dict]:
    """One AdamW step on a batch (jitted; shard ``scenes`` over devices for data parallelism).

    The optimiser is rebuilt from ``(train_config, steps_per_epoch)`` inside the trace, so equal
    settings reuse the compiled step. ``variant_flags``: see :func:`layout_loss`.
    """
    (loss, metrics), grads = jax.value_and_grad(layout_loss, has_aux=True)(
        state.params,
        scenes,
        key,
        config=config,
        train_config=train_config,
        quantizer=quantizer,
        ergonomic_fn=ergonomic_fn,
        variant_flags=variant_flags,
    )
    optimizer = make_optimizer(train_config, steps_per_epoch)
    with jax.numpy_dtype_promotion("standard"):  # optax mixes Python floats with int32 counts
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    return TrainState(params, opt_state), {**metrics, "loss": loss}


@eqx.filter_jit
def evaluate_batch(
    params: dict,
    scenes: Scene,
    config: TransformerConfig,
    train_config: TrainConfig,
    quantizer: Quantizer,
    ergonomic_fn: BatchErgonomicFn = batch_ergonomic_loss,
    variant_flags: Float[Array, " 2"] | None = None,
) -> dict:
    """Cross-entropy and ergonomic loss of a batch without augmentation or dropout."""
    loss, metrics = layout_loss(
        params,
        scenes,
        None,
        config=config,
        train_config=train_config,
        quantizer=quantizer,
        ergonomic_fn=ergonomic_fn,
        with_ergonomic=True,
        variant_flags=variant_flags,
    )
    return {**metrics, "loss": loss}


def _as_float32(scenes: Scene) -> Scene:
    return jax.tree.map(
        lambda a: (
            np.asarray(a, np.float32)
            if np.issubdtype(np.asarray(a).dtype, np.floating)
            else np.asarray(a)
        ),
        scenes,
    )


def _check_scenes(scenes: Scene, name: str) -> None:
    if np.asarray(scenes.x).ndim != 2:
        raise ShapeError(f"{name} must be a batch of scenes (x of shape [B, N])")
    if np.any(np.asarray(scenes.category)[:, 0] != 0):
        raise ShapeError(f"slot 0 of every scene in {name} must be the room")
    for field in ("orientation", "x", "y", "width", "depth"):
        if not np.all(np.isfinite(np.asarray(getattr(scenes, field)))):
            raise RangeError(f"{name}.{field} contains NaN or infinite values")


def _metadata(config, train_config, quantizer, max_objects, room_type) -> dict:
    metadata = model_metadata(LayoutModel({}, quantizer, config, max_objects, room_type))
    metadata["train_config"] = {
        name: getattr(train_config, name) for name in TrainConfig.__dataclass_fields__
    }
    return metadata


def data_loss_scale(
    scenes: Scene,
    quantile: float,
    ergonomic_fn: BatchErgonomicFn = batch_ergonomic_loss,
    batch_size: int = 64,
) -> float:
    """The ``quantile`` of the ergonomic losses of ``scenes`` (``loss_scale_quantile``).

    Scored in chunks of ``batch_size`` (one compile); raises if the quantile is not positive.
    """
    n = scenes.x.shape[0]
    score = jax.jit(ergonomic_fn)
    losses = []
    for start in range(0, n, batch_size):
        idx = np.minimum(np.arange(start, start + batch_size), n - 1)  # last chunk: padded
        chunk = jax.tree.map(lambda a, i=idx: jnp.asarray(a[i]), scenes)
        losses.append(np.asarray(score(chunk))[: n - start])
    scale = float(np.quantile(np.concatenate(losses), quantile))
    if not scale > 0:
        raise RangeError(
            f"the {quantile} quantile of the training set's ergonomic loss is {scale}; "
            "choose a higher loss_scale_quantile or set loss_scale"
        )
    return scale


def data_sharding(devices=None) -> tuple[NamedSharding, NamedSharding]:
    """(batch-sharded, replicated) shardings over a 1-D ``"data"`` mesh of ``devices``."""
    mesh = Mesh(np.asarray(jax.devices() if devices is None else devices), ("data",))
    return NamedSharding(mesh, PartitionSpec("data")), NamedSharding(mesh, PartitionSpec())


def train(
    train_scenes: Scene,
    val_scenes: Scene,
    *,
    config: TransformerConfig,
    train_config: TrainConfig | None = None,
    room_type: str = "all",
    quantizer: Quantizer | None = None,
    initial_params: dict | None = None,
    checkpoint_dir: str | Path | None = None,
    ergonomic_fn: BatchErgonomicFn = batch_ergonomic_loss,
    devices=None,
    progress: bool = True,
    callback: Callable[[int, dict], None] | None = None,
    shared_variants: bool = False,
) -> TrainResult:
    """Train a layout transformer (sec. 5.3.3), keeping the best-validation parameters.

    Each epoch shuffles the training layouts, augments every sample (mirror, 90° turns, free-object
    permutation), and takes ``len(train) // batch_size`` AdamW steps; the validation
    cross-entropy decides which epoch's parameters are kept.

    Args:
        train_scenes, val_scenes: batches of scenes with the same slot count N.
        config: network configuration; ``max_length`` must be ``6 N + 1`` or more.
        train_config: optimisation settings and the loss variant (default :class:`TrainConfig`);
            with ``loss_scale_quantile`` set, ``loss_scale`` is resolved on ``train_scenes``
            (the resolved value is stored in the checkpoints' settings).
        room_type: label stored with the model.
        quantizer: token quantiser (default: spanning the training set); pass the pretrained
            model's one when fine-tuning.
        initial_params: start from these parameters (transfer learning) instead of a fresh init.
        checkpoint_dir: if given, ``last.msgpack`` (full state, every epoch) and
            ``best.msgpack`` (best model) are written there atomically, and an existing
            ``last.msgpack`` is resumed from.
        ergonomic_fn: scores a batch of scenes [B, N] -> [B] (default ``batch_ergonomic_loss``;
            it is called on whole batches, never vmapped).
        devices: devices of the data-parallel mesh (default ``jax.devices()``); the batch size
            must be divisible by their number.
        progress: show a tqdm progress bar with the losses.
        callback: called as ``callback(epoch, metrics)`` after each epoch's checkpoint.
        shared_variants: pass the variant to the step as traced flags, so that runs of all
            four variants with otherwise equal settings compile one step (the ablation; every
            variant then pays for computing ``E(S)`` and ``L_E``).

    Returns:
        :class:`TrainResult` with the best model, the loss history and the last state.

    Raises:
        FileFormatError: ``checkpoint_dir`` holds a corrupt checkpoint or one of a run with other
            settings (nothing is overwritten).
    """
    train_config = TrainConfig() if train_config is None else train_config
    _check_scenes(train_scenes, "train_scenes")
    _check_scenes(val_scenes, "val_scenes")
    train_scenes, val_scenes = _as_float32(train_scenes), _as_float32(val_scenes)
    n_train, max_objects = train_scenes.x.shape
    if val_scenes.x.shape[1] != max_objects:
        raise ShapeError("train_scenes and val_scenes must have the same slot count N")
    if config.max_length < sequence_length(max_objects) - 1:
        raise RangeError(
            f"config.max_length={config.max_length} is too short for {max_objects} slots; "
            f"use at least {sequence_length(max_objects) - 1}"
        )
    batch = train_config.batch_size
    n_devices = len(jax.devices() if devices is None else devices)
    if batch % n_devices:
        raise RangeError(f"batch_size {batch} must be divisible by the {n_devices} devices")
    if n_train < batch:
        raise RangeError(f"need at least batch_size={batch} training scenes, got {n_train}")
    if quantizer is None:
        quantizer = quantizer_from_scenes(jax.tree.map(jnp.asarray, train_scenes))
    quantizer = Quantizer(
        jnp.asarray(quantizer.low, jnp.float32),
        jnp.asarray(quantizer.high, jnp.float32),
        quantizer.resolution,
    )
    if train_config.loss_scale_quantile is not None:
        scale = data_loss_scale(train_scenes, train_config.loss_scale_quantile, ergonomic_fn, batch)
        train_config = dataclasses.replace(train_config, loss_scale=scale)
    steps_per_epoch = n_train // batch
    optimizer = make_optimizer(train_config, steps_per_epoch)
    root_key = jax.random.key(train_config.seed)
    params = init_params(config, root_key) if initial_params is None else initial_params
    state = TrainState(params, optimizer.init(params))
    metadata = _metadata(config, train_config, quantizer, max_objects, room_type)
    history: list[dict] = []
    best_params, best_val, start_epoch = params, math.inf, 0

    last_path = best_path = None
    if checkpoint_dir is not None:
        last_path = Path(checkpoint_dir) / "last.msgpack"
        best_path = Path(checkpoint_dir) / "best.msgpack"
        if last_path.exists():
            restored, saved = load_checkpoint(last_path, {"state": state, "best": params})
            for name in ("config", "train_config", "quantizer", "max_objects"):
                if saved.get(name) != json.loads(json.dumps(metadata[name])):
                    raise FileFormatError(
                        f"{last_path} belongs to a run with a different {name} "
                        f"({saved.get(name)} vs {metadata[name]}); choose another checkpoint_dir"
                    )
            state, best_params = restored["state"], restored["best"]
            history, best_val = saved["history"], saved["best_val"]
            start_epoch = saved["epoch"]

    flags = None
    step_config = train_config
    if shared_variants:
        flags = jnp.asarray(VARIANTS[train_config.variant], jnp.float32)
        step_config = dataclasses.replace(train_config, variant="full")
    batch_sharding, replicated = data_sharding(devices)
    state = jax.device_put(state, replicated)
    quantizer = jax.device_put(quantizer, replicated)
    val_batch = min(batch, val_scenes.x.shape[0])
    val_batch -= val_batch % n_devices
    bar = tqdm(
        total=train_config.epochs * steps_per_epoch,
        initial=start_epoch * steps_per_epoch,
        disable=not progress,
        desc=f"train {train_config.variant}",
    )
    for epoch in range(start_epoch, train_config.epochs):
        epoch_key = jax.random.fold_in(root_key, epoch + 1)
        order = np.asarray(jax.random.permutation(jax.random.fold_in(epoch_key, 0), n_train))
        sums = {}
        for step in range(steps_per_epoch):
            idx = order[step * batch : (step + 1) * batch]
            scenes = jax.device_put(
                jax.tree.map(lambda a, i=idx: a[i], train_scenes), batch_sharding
            )
            state, metrics = train_step(
                state, scenes, jax.random.fold_in(epoch_key, step + 1), config, step_config,
                steps_per_epoch, quantizer, ergonomic_fn, flags,
            )  # fmt: skip
            for name, value in metrics.items():
                sums[name] = sums.get(name, 0.0) + float(value)
            bar.update(1)
            bar.set_postfix({k: f"{float(v):.3f}" for k, v in metrics.items() if k != "loss"})
        record = {
            "epoch": epoch + 1,
            **{f"train_{k}": v / steps_per_epoch for k, v in sums.items()},
        }
        record.update(
            _evaluate(
                state.params,
                val_scenes,
                val_batch,
                batch_sharding,
                config,
                step_config,
                quantizer,
                ergonomic_fn,
                flags,
            )  # fmt: skip
        )
        history.append(record)
        if record["val_ce"] < best_val:
            best_val, best_params = record["val_ce"], state.params
            if best_path is not None:
                save_model(
                    best_path, _model(best_params, quantizer, config, max_objects, room_type)
                )
        bar.set_postfix(val_ce=f"{record['val_ce']:.3f}", val_ergo=f"{record['val_ergo']:.3f}")
        if last_path is not None:
            save_checkpoint(
                last_path,
                {"state": state, "best": best_params},
                {**metadata, "epoch": epoch + 1, "history": history, "best_val": best_val},
            )
        if callback is not None:
            callback(epoch + 1, record)
    bar.close()
    model = _model(best_params, quantizer, config, max_objects, room_type)
    return TrainResult(model, history, state)


def _model(params, quantizer, config, max_objects, room_type) -> LayoutModel:
    return LayoutModel(
        jax.device_get(params), jax.device_get(quantizer), config, max_objects, room_type
    )


def _evaluate(
    params, scenes, batch, sharding, config, train_config, quantizer, ergonomic_fn, flags=None
):
    n = scenes.x.shape[0]
    sums, count = {}, 0
    for start in range(0, n - batch + 1, batch):
        chunk = jax.device_put(jax.tree.map(lambda a, s=start: a[s : s + batch], scenes), sharding)
        metrics = evaluate_batch(
            params, chunk, config, train_config, quantizer, ergonomic_fn, flags
        )
        for name, value in metrics.items():
            sums[name] = sums.get(name, 0.0) + float(value)
        count += 1
    return {f"val_{k}": v / max(count, 1) for k, v in sums.items()}


def trim_slots(dataset: LayoutDataset, max_objects: int) -> LayoutDataset:
    """The scenes of ``dataset`` with at most ``max_objects`` slots in use, padded to that many.

    The synthetic generator occasionally places more objects than a model's slot count; such
    scenes (about 1 % of bedrooms at 16 slots) are left out rather than cut.
    """
    keep = np.asarray(dataset.scenes.mask).sum(axis=1) <= max_objects
    slot_fields = ("category", "orientation", "x", "y", "width", "depth", "mask")
    scenes = eqx.tree_at(
        lambda s: tuple(getattr(s, f) for f in slot_fields),
        dataset.scenes,
        tuple(jnp.asarray(getattr(dataset.scenes, f))[:, :max_objects] for f in slot_fields),
    )
    return LayoutDataset(*jax.tree.map(lambda a: a[keep], (scenes, dataset.flaws)))


def add_loss_arguments(parser) -> None:
    """The command-line options of the ergonomic loss (``TrainConfig`` fields of the same names)."""
    parser.add_argument("--ergonomic-mode", default="linear", choices=ERGONOMIC_MODES)
    parser.add_argument(
        "--ergonomic-candidates", type=int, default=8, help="values per token ('candidates')"
    )
    parser.add_argument(
        "--ergonomic-tokens", type=int, default=None, help="tokens scored per layout (all)"
    )
    parser.add_argument("--sigma", type=float, default=1.0, help="eq. 5.10 window width, bins")
    parser.add_argument("--ergonomic-weight", type=float, default=1.0, help="λ on β_E")
    parser.add_argument(
        "--loss-scale-quantile",
        type=float,
        default=None,
        help="divide E(S) by this quantile of the data's E (default: by 5)",
    )


def main(argv: list[str] | None = None) -> None:
    """Train a ``small`` model on synthetic layouts and save it (the shipped checkpoint).

    ``python -m ergojax.layout.train --room bedroom --out bedroom_small.msgpack``
    """
    import argparse

    from ergojax.layout.data import synthetic_dataset, train_val_split
    from ergojax.layout.model import preset

    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument("--room", default="bedroom")
    parser.add_argument("--n", type=int, default=4000, help="synthetic layouts (10%% validation)")
    parser.add_argument("--flaw-rate", type=float, default=0.3)
    parser.add_argument("--max-objects", type=int, default=16)
    parser.add_argument("--preset", default="small")
    parser.add_argument("--variant", default="full", choices=sorted(VARIANTS))
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--warmup-epochs", type=int, default=1)
    parser.add_argument("--learning-rate", type=float, default=2e-3)
    add_loss_arguments(parser)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint-dir", default=None, help="resumable run folder")
    parser.add_argument("--out", required=True, help="model file to write (.msgpack)")
    args = parser.parse_args(argv)
    data = synthetic_dataset(
        args.room, args.n, args.flaw_rate, jax.random.key(args.seed), dtype=jnp.float32
    )
    data = trim_slots(data, args.max_objects)
    train_data, val_data = train_val_split(data, 0.1, jax.random.key(args.seed + 1))
    train_config = TrainConfig(
        variant=args.variant, epochs=args.epochs, warmup_epochs=args.warmup_epochs,
        learning_rate=args.learning_rate, seed=args.seed, ergonomic_mode=args.ergonomic_mode,
        ergonomic_candidates=args.ergonomic_candidates, ergonomic_tokens=args.ergonomic_tokens,
        sigma=args.sigma, ergonomic_weight=args.ergonomic_weight,
        loss_scale_quantile=args.loss_scale_quantile,
    )  # fmt: skip
    config = preset(args.preset, max_length=sequence_length(args.max_objects) - 1)
    result = train(
        train_data.scenes, val_data.scenes, config=config, train_config=train_config,
        room_type=args.room, checkpoint_dir=args.checkpoint_dir,
    )  # fmt: skip
    save_model(args.out, result.model)
    best = min(result.history, key=lambda r: r["val_ce"])
    print(json.dumps({"out": args.out, "best_epoch": best["epoch"], **best}))


if __name__ == "__main__":
    main()
