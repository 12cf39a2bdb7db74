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
# # Sensitivity of the kinetic energy, the chaos horizon, and calibration with optax
#
# The objective is the time average of the total kinetic energy over the recorded times `t >= average_from`
# (the mean of a `sphere-md run` file's `kinetic_energy` there). `sphere_md.sensitivity.sensitivity`
# differentiates it with respect to any model parameter through the whole `lax.scan` (reverse mode with nested
# remat, or forward mode). Sizes here are tiny so the notebook runs in well under a minute;
# `experiments/gradient_horizon.py` and `experiments/calibrate_*.py` are the full-size versions
# (docs/sensitivity.md).

# %%
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("JAX_ENABLE_X64", "1")  # validation-grade derivatives
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import sphere_md as sm
from sphere_md.calibration import analytic_gamma_n, calibrate_restitution, calibrate_steady_ke
from sphere_md.sensitivity import ensemble_states, finite_difference, kinetic_energy_jacobian, sensitivity

# %% [markdown]
# ## 1. A short horizon: autodiff equals finite differences
# A driven bed (the bottom parallel vibrates, `drive_amplitude` A = 0.15 d at `drive_frequency` f = 2) of 12 disks
# on a sphere of radius 4, over one time unit. Forward mode here (one tangent per parameter).

# %%
params = sm.Params(radius=4.0, drive_amplitude=0.15, drive_frequency=2.0)
states = ensemble_states(params, 12, 2, seed=0, dtype=jnp.float64)
run = dict(steps=500, dt=2e-3, record_every=25, average_from=0.0)
res = sensitivity(params, states, ("gamma_n", "k_n"), mode="forward", **run)
fd, fd_se, _ = finite_difference(params, states, "gamma_n", 1e-4 * 25.0, **run)
print(f"J = {res.objective:.6g} +- {res.objective_stderr:.2g}")
print(f"dJ/dgamma_n: autodiff {res.gradient['gamma_n']:.10g}, central difference {fd:.10g}")
print(f"dJ/dk_n: autodiff {res.gradient['k_n']:.10g}")
res.to_xarray()

# %% [markdown]
# ## 2. The chaos horizon and the remedy
# One forward pass gives dKE(t_k)/dgamma_n at every record, hence the derivative of the running average for every
# horizon T. The exact derivative of a single chaotic trajectory grows like exp(lambda T) (Metz et al. 2021): its
# spread over replicas explodes within a few time units. Truncated backpropagation (`window = tau`: the tangent is
# reset at every window start) keeps only the response over lags below tau and stays bounded.

# %%
states4 = ensemble_states(params, 12, 4, seed=10, dtype=jnp.float64)
long = dict(steps=1000, dt=2e-3, record_every=25)
ke, jac, _ = kinetic_energy_jacobian(params, states4, ("gamma_n",), **long)
_, jac_w, _ = kinetic_energy_jacobian(params, states4, ("gamma_n",), window=1.0, **long)
times = 2e-3 * 25 * np.arange(ke.shape[1])
count = np.arange(1, ke.shape[1] + 1)
running = np.cumsum(jac[..., 0], axis=1) / count
running_w = np.cumsum(jac_w[..., 0], axis=1) / count
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.semilogy(times[1:], running[:, 1:].var(0, ddof=1), label="exact autodiff")
ax.semilogy(times[1:], running_w[:, 1:].var(0, ddof=1), label="window tau = 1")
ax.set(xlabel="horizon T [sqrt(d/g)]", ylabel="variance of dJ_T/dgamma_n over replicas")
ax.legend()
fig.tight_layout()

# %% [markdown]
# ## 3. Calibration (a): gamma_n for a target restitution
# Gradient descent (optax) through one simulated head-on collision at dt = 1e-4, compared with the analytic
# inversion of e = exp(-beta t_c).

# %%
cal = calibrate_restitution(0.5, dt=1e-4)
print(cal.summary())
print(f"analytic gamma_n for e = 0.5: {analytic_gamma_n(0.5):.6g}")
[(h["gamma_n"], round(h["restitution"], 6)) for h in cal.history]

# %% [markdown]
# ## 4. Calibration (b): (gamma_n, k_n) for a target steady kinetic energy
# Adam on (log gamma_n, log k_n), loss (log J - log J*)^2, on a fixed ensemble (common random numbers). Here a
# one-time-unit average, short enough for the exact gradient; `experiments/calibrate_steady_ke.py` averages the
# driven steady state over many time units and therefore uses the windowed gradient (`window=...`).

# %%
target = 1.05 * res.objective
steady = calibrate_steady_ke(params, states, target, steps=500, dt=2e-3, record_every=25, average_from=0.0,
                             learning_rate=0.05, max_steps=3)
for h in steady.history:
    print(f"step {h['step']}: gamma_n = {h['gamma_n']:.4g}, k_n = {h['k_n']:.5g}, J = {h['objective']:.5g} "
          f"(target {target:.5g})")
