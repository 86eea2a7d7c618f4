"""One way to address a parameter: the key path of a leaf of a pytree.

A :class:`~ihm_jax.planner.Primitive`, a :class:`~ihm_jax.planner.PlanModel`, a
:class:`~ihm_jax.dynamics.mechanism.Scene` or a hand are pytrees, and every parameter
is one of their leaves. Its address is its key path written with dots,
``"scene.finger.l1"``, ``"durations"``, ``"primitive.scene.mass"`` (for a model); an
element of a leaf adds indices, which index the leaf's trailing axes so that one
address serves a single tree and a batch of them alike (``"durations[0]"`` is
``durations[..., 0]``). The tuner, the design studies, the variants and the closed
loop vary parameters this way; string addresses of the TOML config
(:meth:`ihm_jax.config.Config.numeric_fields`) stay at the config's edge, where one
call (:meth:`~ihm_jax.config.Config.primitive_arrays`) turns them into leaves.

Every function here is pure and jit-, vmap- and grad-safe in the values.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from jax.tree_util import DictKey, GetAttrKey, SequenceKey

__all__ = ["addresses", "get", "replace"]

T = TypeVar("T")
_INDEX = re.compile(r"^(?P<leaf>[^\[\]]+)(?:\[(?P<index>[0-9, ]+)\])?$")


def _key_name(k) -> str:
    if isinstance(k, GetAttrKey):
        return k.name
    if isinstance(k, DictKey):
        return str(k.key)
    if isinstance(k, SequenceKey):
        return str(k.idx)
    raise TypeError(f"unsupported pytree key {k!r}")


def _leaves(tree) -> dict[str, tuple[int, Any]]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {".".join(_key_name(k) for k in path): (i, leaf) for i, (path, leaf) in enumerate(flat)}


def addresses(tree) -> tuple[str, ...]:
    """The address of every leaf of ``tree``, in its flattening order."""
    return tuple(_leaves(tree))


def _parse(address: str, known: Mapping[str, Any]) -> tuple[str, tuple[int, ...] | None]:
    m = _INDEX.match(address.strip())
    name = m.group("leaf") if m else address
    if m is None or name not in known:
        close = difflib.get_close_matches(name, list(known), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"{address!r} is not a leaf of this tree{hint}")
    index = m.group("index")
    return name, (None if index is None else tuple(int(i) for i in index.split(",")))


def get(tree, address: str):
    """The leaf (or element) of ``tree`` at ``address``."""
    known = _leaves(tree)
    name, index = _parse(address, known)
    leaf = known[name][1]
    return leaf if index is None else jnp.asarray(leaf)[(Ellipsis, *index)]


def replace(tree: T, updates: Mapping[str, Any | Callable[[Any], Any]]) -> T:
    """``tree`` with the leaves (or elements) at the given addresses replaced.

    A value replaces the leaf (broadcast to its shape and cast to its dtype, so a
    batch keeps its axes); a callable is applied to the old leaf or element. Element
    addresses (``"start[1]"``) update the leaf's trailing axes. Raises ValueError,
    before any change, for an address that is not a leaf, naming the closest ones.
    """
    known = _leaves(tree)
    parsed = [(_parse(a, known), new) for a, new in updates.items()]
    flat, treedef = jax.tree_util.tree_flatten(tree)
    for (name, index), new in parsed:
        i, _ = known[name]
        old = jnp.asarray(flat[i])
        if index is None:
            value = new(old) if callable(new) else new
            flat[i] = jnp.broadcast_to(jnp.asarray(value, old.dtype), old.shape)
        else:
            at = (Ellipsis, *index)
            value = new(old[at]) if callable(new) else new
            flat[i] = old.at[at].set(jnp.asarray(value, old.dtype))
    return jax.tree_util.tree_unflatten(treedef, flat)
