"""sphere_md: differentiable, vectorised simulation of soft frictional disks on a sphere (JAX).

    import sphere_md as sm
    params = sm.Params(radius=10.0)                      # the paper's defaults
    state = sm.random_state(params, n=100, seed=0)
    result = sm.simulate(params, state, steps=10000, dt=1e-3, record_every=100)
    ds = sm.to_xarray(result)                            # contract.md layout

Layers: backend -> surfaces -> params, state -> forces, neighbors -> integrators -> simulation ->
(ensembles, sensitivity) -> studies, io / cli.  A run's geometry is one surface object, ``params.surface``
(:mod:`sphere_md.surfaces`); ``space`` keeps the jax-md spaces.
"""

import os as _os

# Before jaxlib loads: its persistent-cache loader logs two spurious C++ errors per program on every warm run
# (sphere_md/compile_cache.py); a level the user set is kept.
_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

from sphere_md import analysis, compile_cache, defects, surfaces, trajectory  # noqa: F401  (modules: sm.analysis, ...)
from sphere_md._version import __version__
from sphere_md.forces import Interactions, interactions
from sphere_md.initial import pad_state, random_state
from sphere_md.io import open_sphere_md, read_final_state, to_xarray, write_netcdf
from sphere_md.observables import angular_momentum_z, kinetic_energy, kinetic_energy_rotation
from sphere_md.params import Params, contact_time, pair_contact_time, pair_restitution, wall_damping
from sphere_md.run_config import Adjoint, RunConfig
from sphere_md.sensitivity import sensitivity
from sphere_md.simulation import SimulationResult, simulate
from sphere_md.space import geodesic_distance, sphere_space, strip_space
from sphere_md.state import State, make_state
from sphere_md.sweeps import sweep
from sphere_md.trajectory import simulate_trajectory, write_gsd
from sphere_md.validation import InputError

# JAX's persistent compilation cache by default (sphere_md/compile_cache.py: SPHERE_MD_CACHE_DIR moves it or,
# "off", turns it off; a folder already given to JAX is kept).  Importing compiles nothing, so it applies to
# every program of the process.
compile_cache.enable()

__all__ = [
    "__version__", "Adjoint", "analysis", "angular_momentum_z", "contact_time", "defects", "geodesic_distance", "InputError",
    "interactions", "Interactions", "kinetic_energy", "kinetic_energy_rotation", "make_state", "open_sphere_md",
    "pad_state", "pair_contact_time", "pair_restitution", "Params", "random_state", "read_final_state", "RunConfig",
    "sensitivity", "simulate", "simulate_trajectory", "SimulationResult", "sphere_space", "State", "strip_space", "sweep",
    "surfaces", "to_xarray", "trajectory", "wall_damping", "write_gsd", "write_netcdf",
]
