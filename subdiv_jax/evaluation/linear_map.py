"""A linear map with its own transpose, as one JAX primitive.

``linear_map(forward, transpose, *xs)`` is ``forward(*xs)``, a tuple of
arrays linear in the arrays ``xs``, whose transpose is ``transpose(*cts)``
(a tuple with one cotangent per ``x``). With ``residuals`` (arrays the map
depends on, not linearly: a normal's tangent depends on the primal du, dv),
the functions take them first: ``forward(*residuals, *xs)`` and
``transpose(*residuals, *cts)``. Its rules follow from linearity:
the JVP of ``y = A x`` is ``A dx`` (the same map on the tangents), the
transpose is ``A^T``, and a batch maps through ``vmap`` of both. So the
forward map may be a call with no derivative rules of its own (the fused
CPU products), and ``jax.linear_transpose``, ``jvp``, ``grad`` and ``vmap``
of it still work, in any order and nesting; a tangent of the residuals adds
JAX's JVP of ``forward`` in them (``forward`` must then be differentiable). (JAX's own
``jax.custom_derivatives.linear_call`` has no batching rule.)

The primitive's parameters are jaxprs, which JAX's caches hold weakly: a map
and what its functions close over (a surface's layout) live as long as the
traced code that uses them. ``forward`` is traced when bound, ``transpose``
when first transposed (once per trace of the code that transposes it); they
must not close over traced values. Called outside ``jit``, the map runs op
by op.
"""

from __future__ import annotations

import weakref

import jax
import jax.numpy as jnp
from jax.extend.core import ClosedJaxpr, Primitive, jaxpr_as_fun
from jax.interpreters import ad, batching, mlir

__all__ = ["linear_map"]

# Each bound jaxpr without a traced transpose -> its transpose function. Keyed weakly, and no
# value refers to its key, so an entry goes with the traced code that holds its jaxpr.
_TRANSPOSES: weakref.WeakKeyDictionary[ClosedJaxpr, object] = weakref.WeakKeyDictionary()


def linear_map(forward, transpose, *xs: jax.Array, residuals: tuple[jax.Array, ...] = ()) -> tuple[jax.Array, ...]:
    """``forward(*residuals, *xs)``, linear in ``xs``, transposed by ``transpose(*residuals, *cts)``."""
    residuals = tuple(residuals)
    jaxpr = _traced(forward, _structs((*residuals, *xs)), "forward")
    _TRANSPOSES[jaxpr] = transpose
    return tuple(_linear_map_p.bind(*residuals, *xs, jaxpr=jaxpr, transpose=None, residuals=len(residuals)))


def _traced(function, structs, role: str) -> ClosedJaxpr:
    def checked(*xs):
        outs = function(*xs)
        if not isinstance(outs, (tuple, list)):
            raise TypeError(f"linear_map's {role} must return a tuple of arrays, got {type(outs).__name__}")
        return tuple(outs)

    return jax.make_jaxpr(checked)(*structs)


def _structs(arrays, batch: tuple[int, ...] = ()) -> list[jax.ShapeDtypeStruct]:
    """Shapes and dtypes of arrays or avals, with leading ``batch`` axes."""
    return [jax.ShapeDtypeStruct((*batch, *a.shape), a.dtype) for a in arrays]


def _transposed(jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int) -> ClosedJaxpr:
    if transpose is not None:
        return transpose
    return _traced(_TRANSPOSES[jaxpr], _structs((*jaxpr.in_avals[:residuals], *jaxpr.out_avals)), "transpose")


def _impl(*xs, jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int):
    return jaxpr_as_fun(jaxpr)(*xs)


def _abstract_eval(*xs, jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int):
    return jaxpr.out_avals


def _jvp(primals, tangents, *, jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int):
    params = dict(jaxpr=jaxpr, transpose=transpose, residuals=residuals)
    outs = _linear_map_p.bind(*primals, **params)
    if all(type(t) is ad.Zero for t in tangents):
        return outs, [ad.Zero(jax.typeof(out).to_tangent_aval()) for out in outs]
    fixed, linear = primals[:residuals], primals[residuals:]
    pushed = _linear_map_p.bind(*fixed, *(ad.instantiate_zeros(t) for t in tangents[residuals:]), **params)
    if any(type(t) is not ad.Zero for t in tangents[:residuals]):  # the map itself moves: forward's JVP in them
        moved = jax.jvp(lambda *r: tuple(jaxpr_as_fun(jaxpr)(*r, *linear)), tuple(fixed),
                        tuple(ad.instantiate_zeros(t) for t in tangents[:residuals]))[1]
        pushed = [a + b for a, b in zip(pushed, moved)]
    return outs, pushed


def _transpose(cotangents, *xs, jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int):
    fixed = xs[:residuals]
    if any(ad.is_undefined_primal(x) for x in fixed):
        raise ValueError("a linear map is not linear in its residuals: it cannot be transposed in them")
    cotangents = [ad.instantiate_zeros(ct) for ct in cotangents]
    pulled = _linear_map_p.bind(*fixed, *cotangents, jaxpr=_transposed(jaxpr, transpose, residuals), transpose=jaxpr,
                                residuals=residuals)
    # Inputs other than the linear ones can only be zeros a JVP instantiated: no cotangent flows to them.
    return [None] * residuals + [ct if ad.is_undefined_primal(x) else None for ct, x in zip(pulled, xs[residuals:])]


def _batch(xs, axes, *, jaxpr: ClosedJaxpr, transpose: ClosedJaxpr | None, residuals: int):
    size = next(x.shape[a] for x, a in zip(xs, axes) if a is not None)
    xs = [jnp.broadcast_to(x, (size, *x.shape)) if a is None else jnp.moveaxis(x, a, 0) for x, a in zip(xs, axes)]

    batched = _traced(jax.vmap(jaxpr_as_fun(jaxpr)), _structs(jaxpr.in_avals, (size,)), "batched map")
    # The batched transpose is traced when first needed, as an unbatched map's is.
    _TRANSPOSES[batched] = jax.vmap(_TRANSPOSES[jaxpr] if transpose is None else jaxpr_as_fun(transpose))
    outs = _linear_map_p.bind(*xs, jaxpr=batched, transpose=None, residuals=residuals)
    return outs, [0] * len(outs)


_linear_map_p = Primitive("subdiv_jax_linear_map")
_linear_map_p.multiple_results = True
_linear_map_p.def_impl(_impl)
_linear_map_p.def_abstract_eval(_abstract_eval)
ad.primitive_jvps[_linear_map_p] = _jvp
ad.primitive_transposes[_linear_map_p] = _transpose
batching.primitive_batchers[_linear_map_p] = _batch
mlir.register_lowering(_linear_map_p, mlir.lower_fun(_impl, multiple_results=True))
