"""Surfaces: the geometry of a run in one object (sphere_md.surfaces.base lists what a surface answers).

  Sphere   the sphere of radius R (the paper's band lives on it)      --surface band (default)
  Strip    the flat strip, the R -> infinity limit of the band        --surface strip (= --flat)
  FullSphere  the whole sphere, no parallels, across the poles         --surface sphere-full

A new surface is a module here with a class implementing :class:`Surface`, and its name in :data:`SURFACES`.
"""

from __future__ import annotations

from sphere_md.surfaces.base import Surface
from sphere_md.surfaces.full_sphere import FullSphere
from sphere_md.surfaces.sphere import Sphere, sphere_space
from sphere_md.surfaces.strip import Strip, strip_space

#: the surfaces by their ``--surface`` name
SURFACES = {Sphere.name: Sphere, Strip.name: Strip, FullSphere.name: FullSphere}


__all__ = ["SURFACES", "FullSphere", "Sphere", "Strip", "Surface", "sphere_space", "strip_space"]
