"""The figure and metric code of ``sphere-md reproduce`` on the quick grid's own dataset (docs/results/quick, the
tables and checks `make reproduce` wrote) raises no warning at all, floating-point ones included (issue 22,
item 3): warnings are errors and numpy raises on overflow, invalid and divide, with no filter around the code.

Also with a member whose float32 energies blew up to 1e30 without a guard noticing (what an unstable ablation
member once did, before the speed guard, sphere_md.simulation.FAULTS[4]): squares of such values overflow
float32, and the code must work in float64 from the tables on.
"""

from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import pytest
import xarray as xr

from sphere_md.studies import plan, reproduce
from sphere_md.studies.evaluate import load_folder
from sphere_md.studies.report import report_from_dir

QUICK = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "results", "quick")
PUBLISHED = ("table_", "check_", "fig4_collision")


def _copy(tmp_path):
    for name in os.listdir(QUICK):
        if name.startswith(PUBLISHED) and name.endswith(".nc"):
            shutil.copy(os.path.join(QUICK, name), tmp_path / name)
    return str(tmp_path)


def _figures_and_report(folder):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            tables = load_folder(folder)[0]
            reproduce.figures(folder, tables, plan.GRIDS["quick"], progress=False)
            return report_from_dir(folder)


def test_the_quick_grid_dataset_draws_and_judges_without_a_warning(tmp_path):
    folder = _copy(tmp_path)
    text = _figures_and_report(folder)
    assert "Fig." in text or "fig" in text.lower()
    for name in ("fig2_radius.png", "fig3_number.png", "fig_gravity_off.png", "fig4_mechanism.png"):
        assert os.path.getsize(os.path.join(folder, name)) > 10_000, name


@pytest.mark.parametrize("value", [1e30])
def test_a_blown_up_float32_member_raises_no_overflow(tmp_path, value):
    folder = _copy(tmp_path)
    path = os.path.join(folder, "table_number.nc")
    with xr.open_dataset(path) as ds:
        table = ds.load()
    assert table.kinetic_energy.dtype == np.float32   # the tables keep the runs' float32
    late = table.kinetic_energy.values
    late[0, -5:] = value
    table["kinetic_energy"] = (table.kinetic_energy.dims, late)
    os.remove(path)
    table.to_netcdf(path)
    _figures_and_report(folder)
