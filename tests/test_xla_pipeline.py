"""The tests run under XLA's legacy CPU kernels (tests/conftest.py: faster to compile); users run the default
pipeline (the fusion emitters).  The same runs under both give the same numbers: a falling pile of 80 disks on the
neighbor list and 24 on the all-pairs loop (float64; contacts, walls and the Coulomb cap all active), in this
process and in a child process with the default pipeline (measured 2026-12-24: bit for bit equal)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
from conftest import TEST_XLA_FLAG

CASES = ((80, 4.0, "neighbor"), (24, 2.5, "all"))
NAMES = ("kinetic_energy", "potential_energy", "dissipated_energy", "n_contacts")


def runs():
    """{pairs: {series name: list}} of the cases, in this process's XLA pipeline (float64)."""
    import math

    from sphere_md.initial import random_state
    from sphere_md.params import Params
    from sphere_md.simulation import simulate

    out = {}
    for n, radius, pairs in CASES:
        params = Params(radius=radius, latitude=math.radians(40.0))
        state = random_state(params, n, seed=4, dtype=np.float64)
        series = simulate(params, state, steps=600, dt=1e-3, record_every=100, pairs=pairs).series
        out[pairs] = {k: np.asarray(series[k]).tolist() for k in NAMES}
    return out


CHILD = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, sys.argv[1])
import os
from test_xla_pipeline import runs        # imports conftest, which keeps the default under SPHERE_MD_TEST_XLA
print(json.dumps(dict(runs(), xla_flags=os.environ.get("XLA_FLAGS", ""))))
"""


def test_the_default_pipeline_gives_the_tests_numbers():
    assert TEST_XLA_FLAG in os.environ["XLA_FLAGS"]          # this process and its children: the tests' pipeline
    default = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    default["SPHERE_MD_TEST_XLA"] = "default"
    other = os.environ["XLA_FLAGS"].replace(TEST_XLA_FLAG, "").strip()
    if other:
        default["XLA_FLAGS"] = other
    done = subprocess.run([sys.executable, "-c", CHILD, os.path.dirname(os.path.abspath(__file__))], env=default,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    users_pipeline, tests_pipeline = json.loads(done.stdout.strip().splitlines()[-1]), runs()
    assert TEST_XLA_FLAG not in users_pipeline["xla_flags"]
    for pairs in ("neighbor", "all"):
        a, b = tests_pipeline[pairs], users_pipeline[pairs]
        assert a["n_contacts"] == b["n_contacts"] and max(a["n_contacts"]) > 0, pairs
        assert a["dissipated_energy"][-1] > 0
        for name in ("kinetic_energy", "potential_energy", "dissipated_energy"):
            np.testing.assert_allclose(a[name], b[name], rtol=1e-9, atol=1e-12, err_msg=f"{pairs} {name}")
