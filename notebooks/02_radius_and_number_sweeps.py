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
# # Radius and number sweeps (the data behind Figs. 2 and 3)
#
# `sphere_md.sweep` runs every (radius, n, replica) member of a grid as **one** vmapped, compiled program:
# different N are padded to the largest with an `active` mask, and the radius is a batched traced value.
# The result is an `xarray.Dataset` with dims (radius, n, replica, time). Sizes here are tiny so the
# notebook runs in seconds; `sphere-md reproduce` runs the real grids.

# %%
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
import matplotlib.pyplot as plt
import numpy as np

import sphere_md as sm

# %%
params = sm.Params()
ds = sm.sweep(params, radii=[5.0, 10.0], ns=[20, 40], replicas=2, steps=1500, dt=2e-3, record_every=50,
              zero_momentum=True, seed=0)
ds

# %% [markdown]
# ## Selecting and averaging with xarray
# Replica r starts from exactly the state `sphere-md run --seed r` draws for that radius and n.

# %%
mean = ds.kinetic_energy.mean("replica")
stderr = ds.kinetic_energy.std("replica", ddof=1) / np.sqrt(ds.sizes["replica"])
fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
for radius in ds.radius.values:
    m = mean.sel(radius=radius, n=40)
    e = stderr.sel(radius=radius, n=40)
    axes[0].plot(ds.time, m, label=f"R = {radius:g}")
    axes[0].fill_between(ds.time, m - e, m + e, alpha=0.3)
for n in ds.n.values:
    mean.sel(radius=10.0, n=n).plot(ax=axes[1], label=f"N = {n}")
axes[0].set_title("N = 40: several radii")
axes[1].set_title("R = 10: several N")
for ax in axes:
    ax.legend()
    ax.set_xlabel("time [sqrt(d/g)]")
axes[0].set_ylabel("total kinetic energy [m g d]")
fig.tight_layout()

# %% [markdown]
# ## Energy bookkeeping per member
# The mechanical energy never rises; the KE splits into the rigid rotation about z and the rest.

# %%
audit = ds.total_energy + ds.dissipated_energy - ds.total_energy.isel(time=0)
print("largest |E + W - E0| over all members:", float(np.abs(audit).max()))
rest = (ds.kinetic_energy - ds.kinetic_energy_rotation).mean("replica")
rest.sel(n=40).plot.line(x="time", hue="radius")
plt.ylabel("KE minus rigid rotation [m g d]")

# %% [markdown]
# ## Padding: the `active` mask
# Every member has `max(n)` slots; the padded ones are inactive and count in no observable.

# %%
print(ds.active.sum("particle").to_series())
