"""Frozen dataclasses registered as JAX pytrees.

Fields declared with ``static_field()`` are part of the tree structure (hashable, fix the
shape of the computation); every other field is a leaf (arrays that may be traced,
batched or differentiated).
"""

from __future__ import annotations

import dataclasses

import jax


def static_field(**kwargs):
    """A dataclass field that is pytree metadata rather than a leaf."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and register it with JAX."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


def split_floats(tree):
    """(floating leaves, other leaves, rebuild) of a pytree: the part that is
    differentiated (or linearised) and the part that rides along (flags, counters, keys).
    rebuild(floats, others) puts them back."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    is_float = [jax.numpy.issubdtype(jax.numpy.result_type(a), jax.numpy.floating) for a in leaves]

    def rebuild(floats, others):
        fi, oi = iter(floats), iter(others)
        return jax.tree_util.tree_unflatten(treedef, [next(fi) if f else next(oi) for f in is_float])

    return ([a for a, f in zip(leaves, is_float) if f], [a for a, f in zip(leaves, is_float) if not f], rebuild)
