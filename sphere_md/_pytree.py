"""Frozen dataclasses registered as JAX pytrees (the jax-md / flax ``struct`` pattern, without importing them).

Fields are leaves unless declared with ``static_field()``, which puts them in the treedef (hashable aux data):
such a field is part of the compiled program, not a traced value.
"""

from __future__ import annotations

import dataclasses

import jax


def static_field(**kwargs):
    """A dataclass field kept out of the pytree leaves (compile-time constant)."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def dataclass(cls):
    """Make ``cls`` a frozen dataclass and register it with ``jax.tree_util.register_dataclass``."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
