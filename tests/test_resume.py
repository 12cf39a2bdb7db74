"""Exact checkpoints (issues 4 and 8): a killed or terminated CLI run, resumed, gives the uninterrupted file.

Runs go in 15 chunks of 40 steps (``--checkpoint-every 40``), so the file is rewritten with status "running"
several times a second; the test kills the process (SIGKILL, or SIGTERM) as soon as such a checkpoint appears,
resumes it with ``--resume``, and compares every variable bitwise with an uninterrupted run (float64, CPU).
The subprocesses share the repository's compilation cache, so only the first pays for compiling.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import netCDF4
import numpy as np
import pytest
import xarray as xr

from sphere_md import compile_cache
from sphere_md.cli import main

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=os.path.join(REPO, ".jax_cache"),
           JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1")
RUN = ["run", "--x64", "--radius", "5", "--n", "12", "--steps", "600", "--record-every", "10",
       "--checkpoint-every", "40", "--seed", "3", "--no-progress"]
SWEEP = ["sweep", "--x64", "--radii", "5,6", "--n", "6,10", "--replicas", "2", "--steps", "600", "--record-every",
         "10", "--checkpoint-every", "40", "--seed", "3", "--no-progress"]
# with spin (issue 22): the springs' history is part of the checkpoint and must come back bit for bit
SPIN = ["--spin", "--k-t", "1000", "--wall-friction", "0.3"]
SPIN_RUN = [*RUN, *SPIN, "--n", "50", "--latitude", "20"]   # dense enough that every checkpoint holds springs
SPIN_SWEEP = [*SWEEP, *SPIN]
# the whole sphere (issue 20): disks falling to the south pole, no walls
FULL_RUN = [*RUN, "--surface", "sphere-full", "--n", "30"]
# what each process measures of itself (the run's wall time and its compile and stepping times)
IGNORED_ATTRS = ("wall_time_s", *compile_cache.TIMING_ATTRS)


def _status(path):
    try:
        with netCDF4.Dataset(path) as nc:
            return nc.getncattr("status")
    except (OSError, RuntimeError, AttributeError):
        return None


def _start(argv):
    return subprocess.Popen([sys.executable, "-m", "sphere_md", *argv], env=ENV, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop_at_checkpoint(argv, path, signum, timeout=240):
    """Start ``argv``, wait for a 'running' checkpoint in ``path``, send ``signum``; (returncode, stderr)."""
    proc = _start(argv)
    deadline = time.monotonic() + timeout
    try:
        while _status(path) != "running":
            assert proc.poll() is None, f"the run ended before a checkpoint appeared: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline, "no checkpoint appeared"
            time.sleep(0.01)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def _resume(argv, timeout=240):
    proc = subprocess.run([sys.executable, "-m", "sphere_md", *argv], env=ENV, cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def _assert_same_file(a, b):
    with xr.open_dataset(a) as x, xr.open_dataset(b) as y:
        assert set(x.variables) == set(y.variables)
        for name in x.variables:
            assert x[name].dtype == y[name].dtype, name
            assert np.array_equal(x[name].values, y[name].values, equal_nan=x[name].dtype.kind == "f"), name
        strip = lambda attrs: {k: v for k, v in attrs.items() if k not in IGNORED_ATTRS}  # noqa: E731
        assert strip(x.attrs) == strip(y.attrs)
        assert x.attrs["status"] == "complete"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """Uninterrupted run and sweep files, written in this process by the same CLI."""
    folder = tmp_path_factory.mktemp("reference")
    files = {}
    for kind, argv in (("run", RUN), ("sweep", SWEEP), ("spin-run", SPIN_RUN), ("spin-sweep", SPIN_SWEEP),
                       ("full-run", FULL_RUN)):
        files[kind] = str(folder / f"{kind}.nc")
        assert main([*argv, "--out", files[kind]]) == 0
    return files


@pytest.mark.parametrize("kind", ["run", "sweep", "spin-sweep", "full-run"])
def test_sigkill_then_resume_is_bitwise_the_uninterrupted_run(kind, reference, tmp_path, capsys):
    """Killed in a child process, resumed in this one (which wrote the reference: its compiled programs are
    reused, so the resume costs no compilation); the SIGTERM tests below resume in a fresh child process."""
    argv = {"run": RUN, "sweep": SWEEP, "spin-sweep": SPIN_SWEEP, "full-run": FULL_RUN}[kind]
    out = str(tmp_path / f"{kind}.nc")
    code, err = _stop_at_checkpoint([*argv, "--out", out], out, signal.SIGKILL)
    assert code == -signal.SIGKILL, err
    with xr.open_dataset(out) as killed:
        assert killed.attrs["status"] == "running"
        assert 1 < killed.sizes["time"] < 61
        assert any(name.startswith("checkpoint_carry_") for name in killed.variables)
    capsys.readouterr()
    assert main([kind.removeprefix("spin-").removeprefix("full-"), "--resume", out]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    _assert_same_file(out, reference[kind])


def test_sigterm_then_resume_of_a_spin_run_is_bitwise(reference, tmp_path):
    out = str(tmp_path / "spin.nc")
    code, err = _stop_at_checkpoint([*SPIN_RUN, "--out", out], out, signal.SIGTERM)
    assert code == 130, err
    with xr.open_dataset(out) as stopped:
        assert stopped.attrs["status"] == "interrupted" and int(stopped.attrs["spin"]) == 1
        # the springs are the force model's state: the carry's own field (checkpoint format 2), loaded
        assert not any("spin_history" in name for name in stopped.variables)
        assert np.any(stopped["checkpoint_carry_springs_xi"].values != 0)
    _resume(["run", "--resume", out])
    _assert_same_file(out, reference["spin-run"])


def test_a_float32_sweep_resumes_without_x64(tmp_path):
    """The default precision: a float32 sweep killed at a checkpoint resumes in a process without jax x64 (its
    per-member Params are stored in float64 whatever the run's precision; until 2026-12-24 the resume refused
    them as a 64-bit checkpoint), and the resumed file keeps the records written before the kill."""
    out = str(tmp_path / "sweep32.nc")
    argv = [a for a in SWEEP if a != "--x64"]
    code, err = _stop_at_checkpoint([*argv, "--out", out], out, signal.SIGKILL)
    assert code == -signal.SIGKILL, err
    with xr.open_dataset(out) as killed:
        assert killed.attrs["status"] == "running" and int(killed.attrs["x64"]) == 0
        assert killed["checkpoint_params_k_n"].dtype == np.float64
        assert killed["checkpoint_carry_integrator_pos"].dtype == np.float32
        before = killed.kinetic_energy.load()
    _resume(["sweep", "--resume", out])
    with xr.open_dataset(out) as done:
        assert done.attrs["status"] == "complete" and done.sizes["time"] == 61
        assert done.kinetic_energy.dtype == np.float32
        np.testing.assert_array_equal(done.kinetic_energy.values[..., :before.sizes["time"]], before.values)


def test_sigterm_writes_the_checkpoint_then_resume_is_bitwise(reference, tmp_path, capsys):
    out = str(tmp_path / "run.nc")
    code, err = _stop_at_checkpoint([*RUN, "--out", out], out, signal.SIGTERM)
    assert code == 130, err
    assert f"sphere-md run --resume {out}" in err and "interrupted at step" in err
    with xr.open_dataset(out) as stopped:
        assert stopped.attrs["status"] == "interrupted"
        steps_done = (stopped.sizes["time"] - 1) * 10
    assert steps_done < 600
    # a copy to check the bad resume options against (the resume below rewrites `out`)
    copy = str(tmp_path / "copy.nc")
    shutil.copy(out, copy)
    original = open(copy, "rb").read()
    for argv, message in ((["--n", "13"], "--n 13 contradicts"), (["--dt", "0.002"], "--dt 0.002 contradicts"),
                          (["--flat"], "--flat 1 contradicts"), (["--init", copy], "--init cannot be combined"),
                          (["--gamma-n", "10"], "--gamma-n 10.0 contradicts")):
        code = main(["run", "--resume", copy, *argv])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert main(["sweep", "--resume", copy]) == 2
    assert "is a run file" in capsys.readouterr().err
    assert main(["info", copy]) == 0
    text = capsys.readouterr().out
    assert "status: interrupted" in text and f"progress: step {steps_done} of 600" in text
    assert f"sphere-md run --resume {copy}" in text
    assert open(copy, "rb").read() == original
    # resuming into another file leaves the checkpoint file untouched
    other = str(tmp_path / "other.nc")
    assert main(["run", "--resume", copy, "--out", other]) == 0
    assert open(copy, "rb").read() == original
    _assert_same_file(other, reference["run"])
    _resume(["run", "--resume", out])
    _assert_same_file(out, reference["run"])
    assert main(["run", "--resume", out]) == 2
    assert "complete" in capsys.readouterr().err


def test_checkpoint_round_trip_is_exact_and_a_misfit_is_refused(tmp_path):
    import dataclasses

    from sphere_md import checkpoint as ckpt
    from sphere_md.io import FileFormatError, write_netcdf
    from sphere_md.params import Params

    rng = np.random.default_rng(0)
    tree = {"pos": rng.normal(size=(5, 3)), "step": np.int64(123456789012), "active": np.array([True, False, True]),
            "sum": {"total": np.float32(0.1), "compensation": np.float32(-1e-9)}}
    params = Params(radius=7.0, latitude=0.123456789, flat=True, ablation="no-connection")
    ds = ckpt.add_checkpoint(xr.Dataset(attrs={"format": "sphere_md"}), {"carry": tree, "params": params})
    path = tmp_path / "ck.nc"
    write_netcdf(ds, path)
    back = xr.open_dataset(path).load()
    restored = ckpt.from_variables(back, tree, "carry")
    assert restored["pos"].dtype == np.float64 and np.array_equal(restored["pos"], tree["pos"])
    assert restored["step"] == tree["step"] and restored["active"].dtype == bool
    assert np.array_equal(restored["active"], tree["active"])
    assert restored["sum"]["total"].dtype == np.float32 and restored["sum"]["total"] == tree["sum"]["total"]
    p = ckpt.from_variables(back, params, "params")
    assert float(p.latitude) == 0.123456789 and p.flat and p.ablation == "no-connection"
    with pytest.raises(FileFormatError, match="shape"):
        ckpt.from_variables(back, {**tree, "pos": np.zeros((6, 3))}, "carry")
    with pytest.raises(FileFormatError, match="missing"):
        ckpt.from_variables(back, {**tree, "extra": np.zeros(2)}, "carry")
    with pytest.raises(FileFormatError, match="structure"):
        ckpt.from_variables(back, dataclasses.replace(params, flat=False), "params")
    assert not ckpt.has_checkpoint(ckpt.strip(back))
    # the format: written, stripped with the checkpoint, and a file of another (an older file has none) refused
    assert back.attrs[ckpt.FORMAT_ATTR] == ckpt.FORMAT_VERSION == 2
    assert ckpt.FORMAT_ATTR not in ckpt.strip(back).attrs
    running = back.assign_attrs(kind="run", status="running")
    ckpt.check_resumable(running, "run", "ck.nc")
    older = running.copy()
    older.attrs = {k: v for k, v in running.attrs.items() if k != ckpt.FORMAT_ATTR}
    with pytest.raises(FileFormatError, match=r"^ck.nc holds a checkpoint of format 1, and this sphere_md reads "
                                              r"format 2 .*rerun it from the start"):
        ckpt.check_resumable(older, "run", "ck.nc")


FLOAT32_CHECKPOINT = r"""
import jax, numpy as np, xarray as xr
assert not jax.config.jax_enable_x64
from sphere_md import checkpoint
from sphere_md.params import Params
params = Params(radius=7.5)                      # leaves are Python floats, as the CLI's are
variables, _ = checkpoint.to_variables(params, "params")
assert all(v.attrs["checkpoint_dtype"] == "<f4" for v in variables.values()), variables
back = checkpoint.from_variables(xr.Dataset(variables), params.astype(np.float32), "params")
assert float(back.radius) == 7.5 and back.radius.dtype == np.float32
print("ok")
"""


def test_a_float32_checkpoint_stores_python_float_parameters_in_float32():
    """A float32 run's checkpoint (Params leaves given as Python floats) resumes in float32: the leaves are
    stored as the float32 the run computed with, not as numpy's default float64 (which the reader refuses)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", FLOAT32_CHECKPOINT], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]
