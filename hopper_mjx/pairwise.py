"""Sums whose bits do not depend on how XLA lays out a reduction."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def pairwise_sum(x: jax.Array) -> jax.Array:
    """Sum over the leading axis as a fixed pairwise tree of elementwise adds (zero-padded to a power of
    two), whereas XLA picks a reduction order per program. Two uses rely on it: a batch's statistics
    come out the same whatever its sharding (`rollout.simulate`), and a sum of 2^k equal terms is exact
    (every partial sum is a power of two times the term), so an orbit average of an already symmetric
    value returns it bit for bit (`symmetry`)."""
    size = 1 << max(x.shape[0] - 1, 0).bit_length()
    x = jnp.concatenate([x, jnp.zeros((size - x.shape[0], *x.shape[1:]), x.dtype)])
    while x.shape[0] > 1:
        half = x.shape[0] // 2
        x = x[:half] + x[half:]
    return x[0]
