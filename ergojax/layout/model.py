"""The GPT-2-style layout generator f_θ (sec. 5.3.1, "Sequence generation"; sec. 5.3.3).

A decoder-only transformer in Flax linen: the embeddings of the token, its position S^P and its
attribute index S^I are summed, followed by pre-LayerNorm blocks of causal self-attention and an
MLP, a final LayerNorm and a linear head over the vocabulary. For sampling, every attention layer
keeps a key/value cache; a decode step takes one token per sequence and each sequence of the batch
may sit at its own position (needed for per-layout re-sampling, see ``sample.py``).

The optional floor-plan encoder (sec. 5.3.3, Fig. 5.7) is a small CNN over the 64×64 binary floor
map whose embedding replaces the embedding of the room's six tokens.
"""

from functools import partial
from typing import NamedTuple

import equinox as eqx
import flax.linen as nn
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ergojax.errors import NameLookupError, RangeError
from ergojax.layout.tokens import N_ATTRIBUTE_IDS, TUPLE, VOCAB_SIZE, Quantizer, Tokens


class TransformerConfig(eqx.Module):
    """Hyper-parameters of :class:`LayoutTransformer` (all static).

    Attributes:
        n_layers: number of transformer blocks.
        n_heads: attention heads per block.
        d_model: embedding width.
        dropout: dropout probability (embeddings, attention weights, residual branches).
        max_length: longest token sequence the position embedding covers.
        floor_encoder: whether the room is given as a floor map through the CNN encoder.
        vocab_size: size of the token vocabulary.
    """

    n_layers: int = eqx.field(static=True)
    n_heads: int = eqx.field(static=True)
    d_model: int = eqx.field(static=True)
    dropout: float = eqx.field(static=True)
    max_length: int = eqx.field(static=True)
    floor_encoder: bool = eqx.field(static=True, default=False)
    vocab_size: int = eqx.field(static=True, default=VOCAB_SIZE)

    def __check_init__(self):
        if self.d_model % self.n_heads:
            raise RangeError(
                f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise RangeError(f"dropout must lie in [0, 1), got {self.dropout}")


_PRESETS = {
    # sec. 5.3.3: 12 hidden layers, 8 heads, 256-d embeddings, dropout 0.1 (for GPUs).
    "paper": dict(n_layers=12, n_heads=8, d_model=256, dropout=0.1),
    # Sized to train to convergence on a 2-core CPU in under 30 minutes (about 700 steps of
    # batch 64); no dropout: the synthetic data and the augmentation are plentiful.
    "small": dict(n_layers=3, n_heads=4, d_model=96, dropout=0.0),
    # For tests only: compiles and runs in a fraction of a second.
    "tiny": dict(n_layers=2, n_heads=2, d_model=32, dropout=0.0),
}


def preset(name: str, *, max_length: int, floor_encoder: bool = False) -> TransformerConfig:
    """A named configuration: ``"paper"``, ``"small"`` or ``"tiny"``.

    Args:
        name: preset name.
        max_length: token sequence length L (``tokens.sequence_length(max_objects)``).
        floor_encoder: condition on the floor map through the CNN encoder.
    """
    if name not in _PRESETS:
        raise NameLookupError(f"unknown preset {name!r}; choose one of {sorted(_PRESETS)}")
    return TransformerConfig(**_PRESETS[name], max_length=max_length, floor_encoder=floor_encoder)


class LayerCache(NamedTuple):
    """Keys and values of one attention layer for every position of the sequence."""

    key: Float[Array, "B L H D"]
    value: Float[Array, "B L H D"]


def init_cache(config: TransformerConfig, batch: int) -> tuple[LayerCache, ...]:
    """An empty key/value cache for ``batch`` sequences of up to ``config.max_length`` tokens."""
    shape = (batch, config.max_length, config.n_heads, config.d_model // config.n_heads)
    zeros = jnp.zeros(shape, jnp.float32)
    return tuple(LayerCache(zeros, zeros) for _ in range(config.n_layers))


class _Attention(nn.Module):
    config: TransformerConfig

    @nn.compact
    def __call__(self, h, positions, cache: LayerCache | None, train: bool):
        cfg = self.config
        head = cfg.d_model // cfg.n_heads
        qkv = nn.Dense(3 * cfg.d_model, dtype=jnp.float32, param_dtype=jnp.float32, name="qkv")(h)
        q, k, v = jnp.split(qkv.reshape(*h.shape[:2], 3 * cfg.n_heads, head), 3, axis=2)
        if cache is None:
            key_pos = positions
            keys, values = k, v
        else:
            # Each sequence writes its new keys at its own positions: a scatter, which XLA
            # performs in place inside the sampler's while loop.
            rows = jnp.arange(h.shape[0], dtype=positions.dtype)[:, None]
            keys = cache.key.at[rows, positions].set(k, mode="drop")
            values = cache.value.at[rows, positions].set(v, mode="drop")
            cache = LayerCache(keys, values)
            slots = jnp.arange(cfg.max_length, dtype=positions.dtype)
            key_pos = jnp.broadcast_to(slots, (h.shape[0], cfg.max_length))
        allowed = key_pos[:, None, :] <= positions[:, :, None]  # causal: no look-ahead
        scale = jnp.sqrt(jnp.float32(head))
        dropout = nn.Dropout(cfg.dropout)
        if cache is None or h.shape[1] > 1:
            scores = jnp.einsum("bqhd,bkhd->bhqk", q, keys) / scale
            scores = jnp.where(allowed[:, None], scores, jnp.finfo(jnp.float32).min)
            weights = dropout(jax.nn.softmax(scores, axis=-1), deterministic=not train)
            out = jnp.einsum("bhqk,bkhd->bqhd", weights, values)
        else:
            # One decoded token reads the whole cache: products and sums in the cache's own
            # [B, L, H, D] layout spare the dot its transposed copy of the cache (2.4x faster).
            scores = jnp.sum(q * keys, axis=-1) / scale  # [B, L, H]
            scores = jnp.where(allowed[:, 0, :, None], scores, jnp.finfo(jnp.float32).min)
            weights = dropout(jax.nn.softmax(scores, axis=1), deterministic=not train)
            out = jnp.sum(weights[..., None] * values, axis=1, keepdims=True)
        out = out.reshape(h.shape)
        out = nn.Dense(cfg.d_model, dtype=jnp.float32, param_dtype=jnp.float32, name="out")(out)
        return out, cache


class _Block(nn.Module):
    config: TransformerConfig

    @nn.compact
    def __call__(self, h, positions, cache, train: bool):
        cfg = self.config
        dense = dict(dtype=jnp.float32, param_dtype=jnp.float32)
        a, cache = _Attention(cfg, name="attention")(
            nn.LayerNorm(dtype=jnp.float32, param_dtype=jnp.float32, name="ln1")(h),
            positions,
            cache,
            train,
        )
        h = h + nn.Dropout(cfg.dropout)(a, deterministic=not train)
        m = nn.LayerNorm(dtype=jnp.float32, param_dtype=jnp.float32, name="ln2")(h)
        m = nn.Dense(4 * cfg.d_model, **dense, name="mlp_in")(m)
        m = nn.Dense(cfg.d_model, **dense, name="mlp_out")(nn.gelu(m))
        return h + nn.Dropout(cfg.dropout)(m, deterministic=not train), cache


class FloorEncoder(nn.Module):
    """A small CNN mapping the 64×64 binary floor map to one embedding (replaces AlexNet)."""

    d_model: int

    @nn.compact
    def __call__(self, floor_map: Bool[Array, "B 64 64"]) -> Float[Array, "B D"]:
        h = floor_map.astype(jnp.float32)[..., None]
        for width in (16, 32, 64):
            h = nn.Conv(width, (3, 3), strides=(2, 2), dtype=jnp.float32, param_dtype=jnp.float32)(
                h
            )
            h = nn.relu(h)
        h = h.reshape(h.shape[0], -1)
        return nn.Dense(self.d_model, dtype=jnp.float32, param_dtype=jnp.float32)(h)


class LayoutTransformer(nn.Module):
    """GPT-2-style decoder over layout tokens: ``p(s_i | s_<i, θ) = f_θ(s_<i, s^P_<i, s^I_<i)``.

    Call with ``tokens``, ``positions``, ``attributes`` of shape [B, T]. Without a cache this is
    the teacher-forced forward pass (causal mask over the T tokens). With ``cache`` (from
    :func:`init_cache`) the T tokens are appended at their ``positions`` and attend to every
    cached position up to their own; the updated cache is returned with the logits.

    Attributes:
        config: the :class:`TransformerConfig`.
    """

    config: TransformerConfig

    @nn.compact
    def __call__(
        self,
        tokens: Int[Array, "B T"],
        positions: Int[Array, "B T"],
        attributes: Int[Array, "B T"],
        *,
        floor_map: Bool[Array, "B 64 64"] | None = None,
        cache: tuple[LayerCache, ...] | None = None,
        train: bool = False,
    ):
        cfg = self.config
        embed = dict(param_dtype=jnp.float32, dtype=jnp.float32)
        h = nn.Embed(cfg.vocab_size, cfg.d_model, **embed, name="token_embed")(tokens)
        if cfg.floor_encoder:
            if floor_map is None:
                raise RangeError("this model conditions on the floor map: pass floor_map=")
            room = FloorEncoder(cfg.d_model, name="floor_encoder")(floor_map)
            is_room = (positions >= 1) & (positions <= TUPLE)
            h = jnp.where(is_room[..., None], room[:, None, :], h)
        h = h + nn.Embed(cfg.max_length, cfg.d_model, **embed, name="position_embed")(positions)
        h = h + nn.Embed(N_ATTRIBUTE_IDS, cfg.d_model, **embed, name="attribute_embed")(attributes)
        h = nn.Dropout(cfg.dropout)(h, deterministic=not train)
        new_cache = []
        for i in range(cfg.n_layers):
            h, layer_cache = _Block(cfg, name=f"block_{i}")(
                h, positions, None if cache is None else cache[i], train
            )
            new_cache.append(layer_cache)
        h = nn.LayerNorm(dtype=jnp.float32, param_dtype=jnp.float32, name="ln_final")(h)
        logits = nn.Dense(cfg.vocab_size, dtype=jnp.float32, param_dtype=jnp.float32, name="head")(
            h
        )
        if cache is None:
            return logits
        return logits, tuple(new_cache)


@partial(jax.jit, static_argnums=0)
def init_params(config: TransformerConfig, key: jax.Array) -> dict:
    """Fresh float32 parameters of a :class:`LayoutTransformer`."""
    length = config.max_length
    tokens = jnp.zeros((1, length), jnp.int32)
    positions = jnp.arange(length, dtype=jnp.int32)[None]
    floor = jnp.zeros((1, 64, 64), bool) if config.floor_encoder else None
    return LayoutTransformer(config).init(key, tokens, positions, tokens, floor_map=floor)["params"]


class LayoutModel(eqx.Module):
    """A trained layout generator: parameters plus everything needed to read its tokens.

    Attributes:
        params: Flax parameters of :class:`LayoutTransformer` (float32).
        quantizer: the dataset quantiser the tokens were made with.
        config: the network configuration.
        max_objects: slot count N of the scenes it reads and writes (room included).
        room_type: the room type it was trained on (``"all"`` for a mixed dataset).
    """

    params: dict
    quantizer: Quantizer
    config: TransformerConfig = eqx.field(static=True)
    max_objects: int = eqx.field(static=True)
    room_type: str = eqx.field(static=True, default="all")

    def logits(self, tokens: Tokens, *, floor_map=None) -> Float[Array, "B L V"]:
        """Teacher-forced next-token logits of a batch of sequences (input = all but the last)."""
        return LayoutTransformer(self.config).apply(
            {"params": self.params},
            tokens.tokens[:, :-1],
            tokens.positions[:, :-1],
            tokens.attributes[:, :-1],
            floor_map=floor_map,
        )
