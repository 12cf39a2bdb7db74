# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # sphere_md quickstart
#
# Soft frictional disks on a band of a sphere, under gravity, with the paper's contact law
# (linear spring-dashpot normal force, Coulomb-capped viscous shear). Units: m = g = d = 1.
# This notebook runs one small simulation, checks the energy audit, and looks at the disks.

# %%
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import jax

jax.config.update("jax_enable_x64", True)  # validation-grade precision; float32 is the fast default

import matplotlib.pyplot as plt
import numpy as np

import sphere_md as sm

# %% [markdown]
# ## Parameters and initial state
# `Params` holds traced values (differentiable, batchable); its defaults are the paper's.

# %%
params = sm.Params(radius=8.0)
print(params)
print("pair contact time t_c =", float(sm.pair_contact_time(params)), " restitution e =", float(sm.pair_restitution(params)))
state = sm.random_state(params, n=60, seed=0, zero_momentum=True, dtype=np.float64)

# %% [markdown]
# ## Run: geodesic velocity Verlet, one compiled `lax.scan`

# %%
result = sm.simulate(params, state, steps=4000, dt=1e-3, record_every=50)
ds = sm.to_xarray(result)
ds

# %% [markdown]
# ## The energy audit: KE + PE + W is constant up to integration error

# %%
residual = ds.total_energy + ds.dissipated_energy - ds.total_energy[0]
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ds.kinetic_energy.plot(ax=ax[0], label="kinetic")
ds.kinetic_energy_rotation.plot(ax=ax[0], label="rigid rotation about z")
ds.dissipated_energy.plot(ax=ax[0], label="dissipated work W")
ax[0].legend()
ax[0].set_ylabel("energy [m g d]")
residual.plot(ax=ax[1])
ax[1].set_ylabel("E + W - E(0) [m g d]")
fig.tight_layout()
print("max |E + W - E0| / (KE0 + W_end) =",
      float(np.abs(residual).max() / (ds.kinetic_energy[0] + ds.dissipated_energy[-1])))

# %% [markdown]
# ## The disks on the sphere (Fig. 1 style: true geodesic circles, orthographic view)

# %%
from sphere_md.plots import draw_sphere

fig, axes = plt.subplots(1, 2, figsize=(10, 5))
draw_sphere(axes[0], state.theta, state.phi, 8.0, 45.0, title="initial")
draw_sphere(axes[1], ds.theta, ds.phi, 8.0, 45.0, title=f"t = {float(ds.time[-1]):g}")
fig.tight_layout()

# %% [markdown]
# ## The jax-md style space
# `displacement_fn(Ra, Rb)` is the log map at Rb (components on e_theta, e_phi), `shift_fn` the exp map.

# %%
displacement_fn, shift_fn = sm.sphere_space(params.radius)
a, b = np.array([1.2, 0.3]), np.array([1.4, 0.5])
dR = displacement_fn(a, b)
print("geodesic distance", float(np.linalg.norm(dR)), " shift back:", np.asarray(shift_fn(b, dR)), "vs", a)
