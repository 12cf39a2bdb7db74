"""Exact checkpoints: pytrees (the SimCarry, the Params leaves) to and from netCDF variables, bit for bit.

A checkpoint is everything a run needs to continue as if it had never stopped: the whole
:class:`sphere_md.simulation.SimCarry` (integrator state with its cached accelerations and powers, the
global step counter, the compensated sums of dissipated and injected work, the guard's fault fields, the
neighbor list's capacities) and the Params leaves as the run used them (so no value goes through a decimal
or degree round trip).  The neighbor list itself is not stored (the carry is saved with ``neighbors=None``):
every chunk starts from a fresh build, so rebuilding it on resume with the stored capacities
(``neighbor_capacity``, ``neighbor_skin``) continues bitwise as if the run had never stopped.

Layout in the file: each leaf of a pytree stored under group ``G`` becomes one variable
``checkpoint_G_<path>`` (``<path>`` is the leaf's attribute path, e.g. ``checkpoint_carry_integrator_pos``)
with its own dims ``checkpoint_G_<path>_0``, ``_1``, ... (so no leaf constrains another), its exact dtype
(booleans as int8), and attributes ``checkpoint_dtype`` (the numpy dtype to restore) and
``checkpoint_group``.  The tree structure is not stored as code: the reader rebuilds it from the run's
options (integrator, disk count, members, precision) as a *template* pytree and checks that every leaf
name, shape and dtype kind of the file matches it; the template's ``str(treedef)`` is kept in the
attribute ``checkpoint_<G>_treedef`` for diagnostics and compared too.  Any mismatch is a
:class:`sphere_md.io.FileFormatError`: a checkpoint is restored exactly or not at all.

The attribute ``checkpoint_format`` (:data:`FORMAT_VERSION`) names the carry's layout; a checkpoint of another
format (an older file has none: format 1) is refused with one line by :func:`check_resumable`.

Complete and failed files carry no checkpoint (:func:`strip` removes it): only "running" and
"interrupted" files can be resumed.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from sphere_md.io import FileFormatError

PREFIX = "checkpoint_"
RESUMABLE = ("running", "interrupted")
# The layout of the stored carry.  2: the force model's state (the springs of --spin) is the carry's own field
# ``springs``, no longer the integrator's (``integrator_spin_history``).  Files without the attribute are format 1.
FORMAT_VERSION = 2
FORMAT_ATTR = f"{PREFIX}format"


def _key_name(key) -> str:
    for attr in ("name", "key", "idx"):
        if hasattr(key, attr):
            return str(getattr(key, attr))
    return str(key)


def leaf_names(tree, group: str) -> list[tuple[str, object]]:
    """(variable name, leaf) for every leaf of ``tree``, in treedef order."""
    import jax

    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    out = []
    for path, leaf in flat:
        parts = [_key_name(k).replace(".", "_") for k in path]
        out.append((f"{PREFIX}{group}_" + "_".join(parts), leaf))
    return out


def treedef_text(tree) -> str:
    """The pytree structure as text (class names, static fields), for the consistency check."""
    import jax

    return str(jax.tree_util.tree_structure(tree))


def to_variables(tree, group: str) -> tuple[dict, dict]:
    """(variables, attributes) storing every leaf of ``tree`` exactly (host copies are made here)."""
    import jax

    host = jax.device_get(tree)
    variables = {}
    for name, leaf in leaf_names(host, group):
        # A Python scalar leaf (a Params value given as a float) is stored as the run computed with it: a
        # float32 run's weakly typed float is float32, not numpy's default float64 (which a float32 resume refuses).
        value = np.asarray(jax.numpy.asarray(leaf)) if isinstance(leaf, (bool, int, float)) else np.asarray(leaf)
        dtype = value.dtype
        stored = value.astype(np.int8) if dtype == np.bool_ else value
        dims = tuple(f"{name}_{k}" for k in range(value.ndim))
        variables[name] = xr.Variable(dims, stored, attrs={"checkpoint_dtype": dtype.str if dtype != np.bool_ else "bool",
                                                           "checkpoint_group": group})
    return variables, {f"{PREFIX}{group}_treedef": treedef_text(tree)}


def add_checkpoint(ds: xr.Dataset, trees: dict) -> xr.Dataset:
    """``ds`` with the pytrees of ``trees`` ({group: tree}) stored as checkpoint variables."""
    variables, attrs = {}, dict(ds.attrs)
    attrs[FORMAT_ATTR] = FORMAT_VERSION
    for group, tree in trees.items():
        group_vars, group_attrs = to_variables(tree, group)
        variables.update(group_vars)
        attrs.update(group_attrs)
    ds = ds.assign(variables)
    ds.attrs = attrs
    return ds


def is_checkpoint_attr(name: str) -> bool:
    """Whether a file attribute belongs to the checkpoint (the stored treedefs, the format), not to the run's
    options."""
    return name.startswith(PREFIX) and (name.endswith("_treedef") or name == FORMAT_ATTR)


def has_checkpoint(ds: xr.Dataset, group: str = "carry") -> bool:
    return any(name.startswith(f"{PREFIX}{group}_") for name in ds.variables)


def strip(ds: xr.Dataset) -> xr.Dataset:
    """``ds`` without checkpoint variables, their dims and attributes."""
    drop = [name for name in ds.variables if name.startswith(PREFIX)]
    ds = ds.drop_vars(drop)
    ds.attrs = {k: v for k, v in ds.attrs.items() if not is_checkpoint_attr(k)}
    return ds


def from_variables(ds: xr.Dataset, template, group: str, where: str = "the file", host_values: bool = False):
    """The pytree of ``template``'s structure with every leaf read exactly from ``ds``.

    ``template`` is any pytree of the expected structure whose leaves have ``shape`` and ``dtype`` (arrays or
    ``jax.ShapeDtypeStruct``, e.g. from ``jax.eval_shape``).  Leaves come back as numpy arrays of the stored
    dtype; the dtype *kind* (float, int, bool) and the shape must match the template.
    A 64-bit leaf is refused without jax x64 (a carry written by a float64 run), unless ``host_values``: the
    group holds host constants that the caller casts to the run's dtype itself (a sweep's per-member Params are
    stored in float64 whatever the run's precision, and a float32 sweep must resume without x64).
    """
    import jax

    expected = leaf_names(template, group)
    present = {name for name in ds.variables if name.startswith(f"{PREFIX}{group}_")}
    if not present:
        raise FileFormatError(f"{where} holds no checkpoint (no {PREFIX}{group}_* variables); only files "
                              "with status 'running' or 'interrupted' written by this version can be resumed")
    names = {name for name, _ in expected}
    missing, extra = sorted(names - present), sorted(present - names)
    if missing or extra:
        detail = f"missing {', '.join(missing)}" if missing else f"unexpected {', '.join(extra)}"
        raise FileFormatError(f"{where}: its checkpoint does not fit this configuration ({detail})")
    stored_def = ds.attrs.get(f"{PREFIX}{group}_treedef")
    if stored_def is not None and stored_def != treedef_text(template):
        raise FileFormatError(f"{where}: its checkpoint structure {stored_def} differs from this configuration's "
                              f"{treedef_text(template)}")
    leaves = []
    for name, leaf in expected:
        var = ds[name]
        dtype_text = var.attrs.get("checkpoint_dtype")
        if dtype_text is None:
            raise FileFormatError(f"{where}: checkpoint variable {name} has no checkpoint_dtype attribute")
        dtype = np.dtype(bool) if dtype_text == "bool" else np.dtype(dtype_text)
        value = np.asarray(var.values).astype(dtype, copy=False)
        shape = tuple(leaf.shape) if hasattr(leaf, "shape") else np.shape(leaf)
        if tuple(value.shape) != shape:
            raise FileFormatError(f"{where}: checkpoint variable {name} has shape {value.shape}, this configuration "
                                  f"needs {shape}")
        want = np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype
        if (dtype.kind == "b") != (want.kind == "b") or (dtype.kind == "f") != (want.kind == "f"):
            raise FileFormatError(f"{where}: checkpoint variable {name} is {dtype}, this configuration needs {want}")
        if dtype.itemsize == 8 and dtype.kind in "fiu" and not jax.config.jax_enable_x64 and not host_values:
            raise FileFormatError(f"{where}: its checkpoint is in 64-bit precision; resume it with jax x64 enabled")
        leaves.append(value)
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)


def members_ran_on(ds: xr.Dataset) -> bool:
    """A sweep checkpoint whose status says "failed" while some of its members ran on (``member_status``
    "running"): sweeps before session 20 gave a checkpoint that status as soon as one member's guard fired.  Its
    checkpoint is exact, so it resumes as a "running" one would (:func:`check_resumable`)."""
    status = str(ds.attrs.get("status", ""))
    return (ds.attrs.get("kind", "run") == "sweep" and status.startswith("failed") and "member_status" in ds
            and bool(np.any(np.asarray(ds["member_status"].values).astype(str) == "running")))


def check_resumable(ds: xr.Dataset, kind: str, where: str):
    """Refuse a file that cannot be resumed: another kind, a finished or failed run, or no checkpoint (a sweep
    checkpoint marked "failed" while members ran on, :func:`members_ran_on`, is resumable)."""
    file_kind = ds.attrs.get("kind", "run")
    if file_kind != kind:
        raise FileFormatError(f"{where} is a {file_kind} file; resume it with 'sphere-md {file_kind} --resume'")
    status = str(ds.attrs.get("status", "unknown"))
    if status not in RESUMABLE and not members_ran_on(ds):
        why = {"complete": "it is complete; there is nothing to resume"}.get(
            status, "a guard stopped it; resuming would meet the same fault (rerun with other options)"
            if status.startswith("failed") else "only 'running' or 'interrupted' files can be resumed")
        raise FileFormatError(f"{where} has status {status!r}: {why}")
    if not has_checkpoint(ds):
        raise FileFormatError(f"{where} holds no checkpoint (no {PREFIX}carry_* variables); it cannot be resumed")
    version = int(ds.attrs.get(FORMAT_ATTR, 1))
    if version != FORMAT_VERSION:
        raise FileFormatError(f"{where} holds a checkpoint of format {version}, and this sphere_md reads format "
                              f"{FORMAT_VERSION} (the springs moved into the force model's state): rerun it from the "
                              "start, or resume it with the version that wrote it")
