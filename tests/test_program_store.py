"""sphere_md.program_store: a traced program kept on disk is loaded, not traced again, by a later process (here a new
StoredFunction over the same function: nothing in memory); what it is found by keeps a stale or a different one
from being used; what has no stable name is never stored."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md import program_store
from sphere_md.compile_cache import compile_time
from sphere_md.program_store import StoredFunction

TRACES: list = []


def scaled(x, factor, power, *, offset=0.0):
    TRACES.append(power)          # runs only while JAX traces
    return {"y": x * factor**power + offset, "sum": jnp.sum(x)}


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(program_store, "store_folder", lambda: str(tmp_path / "traced"))
    TRACES.clear()
    return tmp_path / "traced"


def _stored(folder):
    return sorted(p.name for p in folder.glob("*" + program_store._SUFFIX)) if folder.exists() else []


def test_a_stored_program_is_loaded_by_a_new_process_without_tracing(folder):
    x = jnp.arange(4.0)
    first = StoredFunction(scaled, static_argnames=("power",))
    out = first(x, 2.0, 3)
    assert TRACES == [3] and len(_stored(folder)) == 1
    np.testing.assert_array_equal(out["y"], np.arange(4.0) * 8.0)
    again = StoredFunction(scaled, static_argnames=("power",))       # a later process: nothing in memory
    out_again = again(x + 1.0, 2.0, 3, offset=0.0)
    assert TRACES == [3], "the stored program was traced again"
    np.testing.assert_array_equal(out_again["y"], (np.arange(4.0) + 1.0) * 8.0)
    assert again.eval_shape(x, 2.0, 3)["sum"].shape == ()
    assert again._cache_size() == 1
    # .lower(shapes).compile() is the program a call with arrays then runs (one compilation, not two)
    shapes = StoredFunction(scaled, static_argnames=("power",))
    shapes.lower(jax.ShapeDtypeStruct((4,), x.dtype), 2.0, 3).compile()
    with compile_time() as tally:
        shapes(x, 2.0, 3)
    assert tally.programs == 0 and tally.loaded == 0


def test_another_signature_is_another_program(folder):
    f = StoredFunction(scaled, static_argnames=("power",))
    f(jnp.arange(4.0), 2.0, 3)
    f(jnp.arange(4.0), 2.0, 2)                        # another static value
    f(jnp.arange(5.0), 2.0, 3)                        # another shape
    f(jnp.arange(4, dtype=jnp.int32), 2.0, 3)         # another dtype
    assert TRACES == [3, 2, 3, 3] and len(_stored(folder)) == 4
    # the package's source is part of the key: a changed module is a miss
    program_store._package_digest.cache_clear()
    try:
        real = program_store._package_digest()
        program_store._package_digest.cache_clear()
        key = program_store._key(scaled, None, {"power": 3}, jax.tree_util.tree_structure((1.0, 1.0, 0.0)),
                                 [jax.ShapeDtypeStruct((4,), jnp.float32)] * 3)
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(program_store, "_package_digest", lambda: real + "x")
            other = program_store._key(scaled, None, {"power": 3}, jax.tree_util.tree_structure((1.0, 1.0, 0.0)),
                                       [jax.ShapeDtypeStruct((4,), jnp.float32)] * 3)
        assert key != other
    finally:
        program_store._package_digest.cache_clear()


def test_what_has_no_stable_name_is_not_stored(folder):
    def local_power(v):          # a function from outside the modules the store names (here the tests)
        return v

    f = StoredFunction(scaled, static_argnames=("power",))
    for unstable in (object(), local_power):
        assert f._entry((jnp.arange(3.0), 2.0, unstable), {}) is None
    with pytest.raises(program_store._Unstable):
        program_store._token(object())
    # arrays by every element: two large arrays that differ in the middle are two keys (a repr elides it)
    big = np.zeros(5000)
    other = big.copy()
    other[2500] = 1.0
    assert program_store._token(big) != program_store._token(other)
    assert program_store._token(big) == program_store._token(np.zeros(5000))
    # named values: stable text, the same in any process
    assert program_store._token(jnp.float32) == program_store._token(jnp.float32)
    assert "sphere_md.params" in program_store._token(__import__("sphere_md").Params)
    # off (no cache folder): the plain jax.jit, nothing written
    plain = StoredFunction(scaled, static_argnames=("power",))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(program_store, "store_folder", lambda: None)
        np.testing.assert_array_equal(plain(jnp.arange(3.0), 2.0, 2)["y"], np.arange(3.0) * 4.0)
    assert _stored(folder) == []


def test_an_unreadable_stored_program_is_traced_again_and_replaced(folder):
    StoredFunction(scaled, static_argnames=("power",))(jnp.arange(4.0), 2.0, 3)
    (name,) = _stored(folder)
    path = folder / name
    path.write_bytes(b"not a program")
    out = StoredFunction(scaled, static_argnames=("power",))(jnp.arange(4.0), 2.0, 3)
    assert TRACES == [3, 3]
    np.testing.assert_array_equal(out["y"], np.arange(4.0) * 8.0)
    assert path.read_bytes() != b"not a program" and os.path.getsize(path) > 100
    assert not [p for p in os.listdir(folder) if p.startswith(".tmp-")]
