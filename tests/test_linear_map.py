"""linear_map: a linear call with no derivative rules of its own, under every transformation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from subdiv_jax.evaluation.linear_map import linear_map

A = np.random.default_rng(0).normal(size=(5, 3))
B = np.random.default_rng(1).normal(size=(4, 3))


def _opaque(matrix):
    """``x -> matrix @ x`` through a host callback, which has no JVP, transpose or batching rule of its
    own beyond a sequential loop: every derivative below comes from linear_map's rules."""
    def apply(x):
        shape = jax.ShapeDtypeStruct((matrix.shape[0], *x.shape[1:]), x.dtype)
        return jax.pure_callback(lambda x: (matrix @ np.asarray(x)).astype(x.dtype), shape, x, vmap_method="sequential")
    return apply


def _stacked(x):
    """(A x, B x) with transpose (a, b) -> (A^T a + B^T b,), both opaque."""
    def forward(x):
        return _opaque(A)(x), _opaque(B)(x)

    def transpose(a, b):
        return (_opaque(A.T)(a) + _opaque(B.T)(b),)

    return linear_map(forward, transpose, x)


def _dense(x):
    return A @ x, B @ x


def test_forward_and_transpose_must_return_tuples():
    with pytest.raises(TypeError, match="forward must return a tuple"):
        linear_map(_opaque(A), lambda a: (_opaque(A.T)(a),), jnp.ones(3))
    bare = lambda x: linear_map(lambda x: (_opaque(A)(x),), _opaque(A.T), x)  # noqa: E731
    with pytest.raises(TypeError, match="transpose must return a tuple"):
        jax.linear_transpose(bare, jnp.ones(3))((jnp.ones(5),))


def test_values_tangents_and_transposes_are_the_dense_maps():
    x, t = jnp.asarray([0.5, -1.0, 2.0]), jnp.asarray([1.0, 0.25, -3.0])
    a, b = jnp.asarray(np.arange(5.0)), jnp.asarray(np.arange(4.0) - 1)
    for mine, dense in zip(_stacked(x), _dense(x)):
        np.testing.assert_allclose(mine, dense, rtol=1e-5)
    (_, _), (ta, tb) = jax.jvp(_stacked, (x,), (t,))
    np.testing.assert_allclose(ta, A @ t, rtol=1e-6)
    np.testing.assert_allclose(tb, B @ t, rtol=1e-6)
    (pulled,) = jax.linear_transpose(_stacked, x)((a, b))
    np.testing.assert_allclose(pulled, A.T @ a + B.T @ b, rtol=1e-6)
    # Transposing twice gives the map back, through its own forward call.
    twice = jax.linear_transpose(jax.linear_transpose(_stacked, x), (a, b))
    for mine, dense in zip(twice((t,))[0], _dense(t)):
        np.testing.assert_allclose(mine, dense, rtol=1e-6)
    gradient = jax.grad(lambda x: jnp.sum(a * _stacked(x)[0]) + jnp.sum(b * _stacked(x)[1]))(x)
    np.testing.assert_allclose(gradient, A.T @ a + B.T @ b, rtol=1e-6)
    np.testing.assert_allclose(jax.jacfwd(lambda x: _stacked(x)[0])(x), A, rtol=1e-6)
    np.testing.assert_allclose(jax.jacrev(lambda x: _stacked(x)[1])(x), B, rtol=1e-6)


def test_batches_in_any_order_with_derivatives():
    xs = jnp.asarray(np.random.default_rng(2).normal(size=(6, 3, 2)))  # a batch of 6 inputs of (3, 2)
    w = jnp.asarray(np.random.default_rng(3).normal(size=(5, 2)))
    batched = jax.jit(jax.vmap(_stacked))(xs)
    np.testing.assert_allclose(batched[0], np.einsum("ij,bjk->bik", A, xs), rtol=1e-6)
    last = jax.vmap(_stacked, in_axes=2, out_axes=2)(jnp.moveaxis(xs, 0, 2))[1]  # batch axes other than the first
    np.testing.assert_allclose(jnp.moveaxis(last, 2, 0), np.einsum("ij,bjk->bik", B, xs), rtol=1e-6)
    loss = lambda x: jnp.sum(w * _stacked(x)[0]) ** 2  # noqa: E731
    expected = np.stack([2 * np.sum(np.asarray(w) * (A @ x)) * (A.T @ np.asarray(w)) for x in np.asarray(xs)])
    np.testing.assert_allclose(jax.vmap(jax.grad(loss))(xs), expected, rtol=1e-6)
    np.testing.assert_allclose(jax.grad(lambda xs: jnp.sum(jax.vmap(loss)(xs)))(xs), expected, rtol=1e-6)
    # One batched and one unbatched (non-zero) input to the transposed map: the unbatched one is broadcast.
    a_batch, b = jnp.asarray(np.random.default_rng(6).normal(size=(7, 5))), jnp.arange(4.0) - 1
    pulled = jax.vmap(lambda a: jax.linear_transpose(_stacked, jnp.ones(3))((a, b))[0])(a_batch)
    np.testing.assert_allclose(pulled, np.asarray(a_batch) @ A + B.T @ np.asarray(b), rtol=1e-5)
    # A batched cotangent against an unbatched map: the transpose broadcasts.
    cotangents = jnp.asarray(np.random.default_rng(4).normal(size=(6, 5, 2)))
    transposed = jax.vmap(lambda a: jax.linear_transpose(lambda x: _stacked(x)[0], xs[0])(a)[0])(cotangents)
    np.testing.assert_allclose(transposed, np.einsum("ji,bjk->bik", A, cotangents), rtol=1e-6)


def test_gradients_check_in_both_modes_to_second_order():
    x = jnp.asarray(np.random.default_rng(5).normal(size=(3, 2)))
    check_grads(lambda x: jnp.sin(_stacked(x)[0]) * _stacked(x)[1][:1], (x,), order=2, modes=("fwd", "rev"),
                atol=1e-2, rtol=1e-2)
