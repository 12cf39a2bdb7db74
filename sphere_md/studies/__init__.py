"""Studies behind ``sphere-md reproduce``: each module computes data (xarray) that sphere_md.plots draws."""
