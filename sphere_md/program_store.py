"""Traced programs kept across processes: a warm run does not trace its programs again (issue 21, item 2).

JAX's persistent cache (:mod:`sphere_md.compile_cache`) keeps a program's *compiled* code, but finds it by the
program's text, so every process still traces and lowers each program first: ~1.4 s of a warm default
``sphere-md run`` (the run loop alone 0.9 s; docs/results/performance.md, session 21).  :func:`stored_jit` is
``jax.jit`` that also keeps the traced program itself, as ``jax.export`` serializes it (StableHLO), in a folder
beside the compilation cache; a later process with the same package, versions and argument signature loads it
(milliseconds), lowers a call to it (~0.07 s) and finds that call's compiled code in the persistent cache.

What a stored program is found by (:func:`_key`), so that a stale one is never used: the source of every module
of this package (a digest of the files), the versions of jax, jaxlib, jax-md and numpy, the x64 flag, the
backend, $XLA_FLAGS, the function's module and name, its compiler options, its static arguments and the pytree
structure and avals (shape, dtype, weak type) of its other arguments.  Static values are keyed by what they are
(:func:`_token`: numbers, strings, dataclasses field by field, functions by module and qualified name, a closure by
its cells too); a value this cannot name stably (an object known only by its address, a function from outside
sphere_md, jax-md, jax, numpy or functools) is not stored: that call traces as ``jax.jit`` would.

Where programs go: ``<jax_compilation_cache_dir>/traced`` (the cache folder in use, :func:`sphere_md.compile_cache.enable`);
with the cache off nothing is stored and every call is the plain ``jax.jit`` of the function.  The two give the
same program, so results do not depend on the cache (tests/test_program_store.py, bit for bit).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import os
import pickle
import threading
import types

import jax
import numpy as np

from sphere_md.atomic import atomic_output

#: modules whose functions are keyed by name (their code is covered by the package digest or the versions)
_NAMED_MODULES = ("sphere_md", "jax_md", "jax", "numpy", "functools", "operator", "math", "builtins")
_SUFFIX = ".jaxexport"


class _Unstable(Exception):
    """A static value that has no name stable across processes."""


def store_folder() -> str | None:
    """The folder of stored programs: ``traced`` in JAX's compilation-cache folder, None when there is none."""
    base = jax.config.jax_compilation_cache_dir
    return os.path.join(base, "traced") if base else None


@functools.cache
def _package_digest() -> str:
    """sha256 of every .py file of this package (path and bytes): a changed source is another key."""
    root = os.path.dirname(os.path.abspath(__file__))
    digest = hashlib.sha256()
    for folder, subfolders, files in os.walk(root):
        subfolders[:] = sorted(d for d in subfolders if d != "__pycache__")
        for name in sorted(f for f in files if f.endswith(".py")):
            path = os.path.join(folder, name)
            digest.update(os.path.relpath(path, root).encode())
            with open(path, "rb") as handle:
                digest.update(handle.read())
    return digest.hexdigest()


@functools.cache
def _versions() -> str:
    import importlib.metadata as metadata

    out = []
    for dist in ("jax", "jaxlib", "jax-md", "numpy"):
        try:
            out.append(f"{dist}={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            out.append(f"{dist}=?")
    return ",".join(out)


def _token(value, depth: int = 0) -> str:
    """A text that names ``value`` the same way in every process (:class:`_Unstable` where there is none)."""
    if depth > 12:
        raise _Unstable("too deep")
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return f"{type(value).__name__}:{value!r}"
    if isinstance(value, (np.ndarray, np.generic, jax.Array)):
        # by value, every element (a repr would elide the middle of a large array)
        host = np.asarray(value)
        return f"array({host.dtype},{host.shape},{hashlib.sha256(host.tobytes()).hexdigest()[:32]})"
    if isinstance(value, (tuple, list, frozenset, set)):
        items = [_token(v, depth + 1) for v in value]
        return f"{type(value).__name__}({','.join(sorted(items) if isinstance(value, (set, frozenset)) else items)})"
    if isinstance(value, dict):
        return "dict(" + ",".join(f"{_token(k, depth + 1)}={_token(v, depth + 1)}"
                                  for k, v in sorted(value.items(), key=lambda kv: repr(kv[0]))) + ")"
    if isinstance(value, functools.partial):
        return (f"partial({_token(value.func, depth + 1)},{_token(value.args, depth + 1)},"
                f"{_token(value.keywords, depth + 1)})")
    if hasattr(value, "__wrapped__") and callable(value) and not isinstance(value, type):
        return f"wrapped({_token(value.__wrapped__, depth + 1)})"
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType, type)):
        module = getattr(value, "__module__", None) or ""
        if module.split(".")[0] not in _NAMED_MODULES:
            raise _Unstable(f"{value!r} is not from a module the store names")
        name = f"{module}.{value.__qualname__}"
        if isinstance(value, types.FunctionType):
            cells = tuple(c.cell_contents for c in value.__closure__ or ())
            name += f"[{_token(cells, depth + 1)};{_token(value.__defaults__, depth + 1)}]"
        return name
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = ",".join(f"{f.name}={_token(getattr(value, f.name), depth + 1)}" for f in dataclasses.fields(value))
        return f"{_token(type(value), depth + 1)}({fields})"
    text = repr(value)
    if " at 0x" in text or "object at" in text:
        raise _Unstable(f"{text} has no stable name")
    return f"{type(value).__module__}.{type(value).__qualname__}:{text}"


def _aval(leaf) -> jax.ShapeDtypeStruct:
    if isinstance(leaf, jax.ShapeDtypeStruct):
        return leaf
    typed = jax.typeof(leaf)
    return jax.ShapeDtypeStruct(typed.shape, typed.dtype, weak_type=typed.weak_type)


def _configs() -> tuple:
    """The JAX settings a traced program depends on beyond its arguments (part of every key)."""
    return (jax.config.jax_enable_x64, jax.default_backend(), jax.config.jax_default_matmul_precision,
            jax.config.jax_numpy_dtype_promotion, os.environ.get("XLA_FLAGS", ""))


def _key(fun, compiler_options, static: dict, in_tree, avals) -> str:
    tree_text = repr(in_tree)
    if " at 0x" in tree_text:
        raise _Unstable("a pytree node's static data has no stable name")
    material = [
        _package_digest(), _versions(), repr(_configs()), f"{fun.__module__}.{fun.__qualname__}",
        _token(compiler_options), _token(static), tree_text,
        ";".join(f"{a.shape}{a.dtype}{'w' if a.weak_type else ''}" for a in avals),
    ]
    return hashlib.sha256("\n".join(material).encode()).hexdigest()[:40]


@dataclasses.dataclass(frozen=True)
class _Entry:
    """One argument signature's program: ``call(*leaves) -> out_leaves`` (jitted), and the outputs' tree."""

    call: object
    out_tree: object
    out_avals: tuple


class StoredFunction:
    """``jax.jit(fun, static_argnames=..., compiler_options=...)`` that keeps its traced programs on disk
    (:mod:`sphere_md.program_store`).  Call it, ``.lower(...)``, ``.eval_shape(...)`` and ``._cache_size()`` as
    the jitted function."""

    def __init__(self, fun, static_argnames=(), compiler_options=None):
        self._fun = fun
        self._static = tuple(static_argnames)
        self._options = dict(compiler_options) if compiler_options else None
        self._jitted = jax.jit(fun, static_argnames=self._static, compiler_options=self._options)
        self._signature = inspect.signature(fun)
        self._entries: dict[str, _Entry | None] = {}
        self._keys: dict[tuple, str] = {}      # argument signature -> key ("": not stored)
        self._lock = threading.Lock()
        self._key_locks: dict[str, threading.Lock] = {}
        functools.update_wrapper(self, fun)

    # ------------------------------------------------------------------ the jitted function's interface
    def __call__(self, *args, **kwargs):
        found = self._entry(args, kwargs)
        if found is None:
            return self._jitted(*args, **kwargs)
        entry, leaves = found
        return jax.tree_util.tree_unflatten(entry.out_tree, entry.call(*leaves))

    def lower(self, *args, **kwargs):
        found = self._entry(args, kwargs)
        if found is None:
            return self._jitted.lower(*args, **kwargs)
        entry, leaves = found
        return entry.call.lower(*[_aval(leaf) for leaf in leaves])

    def eval_shape(self, *args, **kwargs):
        found = self._entry(args, kwargs)
        if found is None:
            return self._jitted.eval_shape(*args, **kwargs)
        return jax.tree_util.tree_unflatten(found[0].out_tree, list(found[0].out_avals))

    def _cache_size(self) -> int:
        """The programs held in this process: the plain jit's and one per stored signature in use."""
        calls = [e.call for e in list(self._entries.values()) if e is not None]
        return self._jitted._cache_size() + sum(c._cache_size() for c in calls)

    # ------------------------------------------------------------------ the store
    def _split(self, args, kwargs):
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        static = {k: v for k, v in bound.arguments.items() if k in self._static}
        dynamic_names = tuple(k for k in bound.arguments if k not in self._static)
        return static, dynamic_names, tuple(bound.arguments[k] for k in dynamic_names)

    def _entry(self, args, kwargs):
        """(entry, the dynamic arguments' leaves), or None where nothing is stored (no folder, an unstable key,
        or a program export cannot serialize)."""
        folder = store_folder()
        if folder is None or jax.device_count() != 1 or not hasattr(jax, "typeof"):
            return None                       # (sharded members keep jax.jit's own placement; an older jax: none)
        static, names, dynamic = self._split(args, kwargs)
        leaves, in_tree = jax.tree_util.tree_flatten(dynamic)
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            return None                       # called inside another trace: inlined there, nothing to keep
        avals = [_aval(leaf) for leaf in leaves]
        # the key's tokens and digest once per signature, not at every call (the run loop is called every chunk)
        try:
            signature = (in_tree, tuple((a.shape, a.dtype, a.weak_type) for a in avals),
                         tuple(static.items()), _configs())
            key = self._keys.get(signature)
        except TypeError:            # an unhashable static value: keyed from scratch
            signature, key = None, None
        if key is None:
            try:
                key = _key(self._fun, self._options, static, in_tree, avals)
            except _Unstable:
                key = ""
            if signature is not None:
                self._keys[signature] = key
        if not key:
            return None
        entry = self._entries.get(key, False)
        if entry is False:
            with self._lock:
                key_lock = self._key_locks.setdefault(key, threading.Lock())
            with key_lock:
                entry = self._entries.get(key, False)
                if entry is False:
                    entry = self._load_or_export(os.path.join(folder, key + _SUFFIX), static, names, in_tree,
                                                 avals)
                    self._entries[key] = entry
        return None if entry is None else (entry, leaves)

    def _load_or_export(self, path, static, names, in_tree, avals) -> _Entry | None:
        from jax import export

        exported = out_tree = None
        try:
            with open(path, "rb") as handle:
                out_tree, serialized = pickle.load(handle)
            exported = export.deserialize(bytearray(serialized))
        except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError, ImportError):
            exported = None                  # none yet, or unreadable: trace it again
        if exported is None:
            trees = []

            def flat(*leaves):
                values = jax.tree_util.tree_unflatten(in_tree, leaves)
                out = self._fun(**dict(zip(names, values, strict=True)), **static)
                out_leaves, tree = jax.tree_util.tree_flatten(out)
                trees.append(tree)
                return out_leaves

            # its own name in JAX's logs ("Finished tracing scan_records_exported"): a warm process has none
            flat.__name__ = flat.__qualname__ = f"{self._fun.__name__}_exported"
            try:
                exported = export.export(jax.jit(flat, compiler_options=self._options))(*avals)
                serialized = exported.serialize()
            except Exception:   # noqa: BLE001  (a program export cannot carry is traced by jax.jit each time)
                return None
            out_tree = trees[-1]
            try:
                os.makedirs(os.path.dirname(path), exist_ok=True)
                with atomic_output(path) as temporary, open(temporary, "wb") as handle:
                    handle.write(pickle.dumps((out_tree, bytes(serialized))))
            except OSError:
                pass                          # an unwritable folder must never stop a run

        def call(*leaves):
            return exported.call(*leaves)

        call.__name__ = call.__qualname__ = self._fun.__name__
        # one placement for every leaf, so that .lower(shapes) and a call with arrays (committed or not) are the
        # same program (the call's own shardings would otherwise make it a second one)
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        in_shardings = tuple(device for _ in exported.in_avals)
        out_avals = tuple(jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type) for a in exported.out_avals)
        return _Entry(call=jax.jit(call, in_shardings=in_shardings, compiler_options=self._options), out_tree=out_tree,
                      out_avals=out_avals)


def stored_jit(fun=None, *, static_argnames=(), compiler_options=None):
    """``jax.jit`` whose traced programs persist across processes (:class:`StoredFunction`); usable as a decorator
    (``@stored_jit(static_argnames=...)``) or called on a function."""
    if fun is None:
        return functools.partial(stored_jit, static_argnames=static_argnames, compiler_options=compiler_options)
    return StoredFunction(fun, static_argnames=static_argnames, compiler_options=compiler_options)
