"""Norms and divisions whose values and gradients stay finite at zero (STYLE.md, MuJoCo MJX)."""

import jax.numpy as jnp
from jaxtyping import Array, Float


def safe_norm(x: Float[Array, "... d"]) -> Float[Array, "..."]:
    """Euclidean norm over the last axis, 0 with gradient 0 at the zero vector.

    The double `where` keeps `sqrt` away from 0 in the branch that is not taken, so the
    gradient of the taken branch is finite (the NaN of d sqrt(0) never enters the product).
    """
    squared = jnp.sum(x * x, axis=-1)
    nonzero = squared > jnp.finfo(x.dtype).tiny
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, squared, 1)), 0)


def safe_normalize(x: Float[Array, "... d"], axis: int = -1) -> Float[Array, "... d"]:
    """Unit vectors along ``axis``; the zero vector maps to zero with a finite gradient."""
    squared = jnp.sum(x * x, axis=axis, keepdims=True)
    nonzero = squared > jnp.finfo(x.dtype).tiny
    return x / jnp.sqrt(jnp.where(nonzero, squared, 1))


def safe_divide(numerator: Float[Array, "..."], denominator: Float[Array, "..."]):
    """`numerator / denominator`, and 0 (gradient 0) where the denominator is 0."""
    nonzero = jnp.abs(denominator) > jnp.finfo(denominator.dtype).tiny
    return jnp.where(nonzero, numerator / jnp.where(nonzero, denominator, 1), 0)
