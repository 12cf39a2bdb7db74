"""Integrators behind one interface (:mod:`sphere_md.integrators.base`); importing registers them."""

from sphere_md.integrators import gear, verlet  # noqa: F401  (registers "gear", "verlet")
from sphere_md.integrators.base import Integrator, StepInfo, available, get_integrator, register

__all__ = ["Integrator", "StepInfo", "available", "get_integrator", "register"]
