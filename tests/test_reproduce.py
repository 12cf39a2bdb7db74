"""A tiny version of `sphere-md reproduce`: every file exists and opens, and REPORT.md's numbers are the data's."""

from __future__ import annotations

import os

import pytest
import xarray as xr

from sphere_md.cli import main
from sphere_md.studies.reproduce import GRIDS, claim_metrics, render_report

EXPECTED_PNG = ("fig1_sphere.png", "fig2_radius.png", "fig3_number.png", "fig4_mechanism.png")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    assert main(["reproduce", "--grid", "tiny", "--out", str(out), "--no-progress"]) == 0
    return out


def test_every_file_is_written_and_opens(reproduced):
    names = os.listdir(reproduced)
    for png in EXPECTED_PNG:
        assert png in names and os.path.getsize(reproduced / png) > 10_000
    netcdf = [n for n in names if n.endswith(".nc")]
    assert len(netcdf) >= 12
    for name in netcdf:
        with xr.open_dataset(reproduced / name) as ds:
            assert ds.attrs.get("format") == "sphere_md" or "check" in ds.attrs or "study" in ds.attrs
            assert "time" in ds.dims
    assert "REPORT.md" in names


def test_report_numbers_are_the_data(reproduced):
    # Recompute every metric from the netCDF files and re-render: the report must be identical.
    metrics = claim_metrics(reproduced)
    report = (reproduced / "REPORT.md").read_text()
    assert report == render_report(metrics, GRIDS["tiny"], "tiny")
    lines = [line for line in report.splitlines() if line.startswith("| ")]
    assert len(lines) >= 8  # header + 7 claim rows
    assert all(line.count(" | ") == 6 for line in lines), "a table row has the wrong number of cells"


def test_report_changes_when_the_data_change(reproduced, tmp_path):
    # A changed data file must change the report: the numbers are not hard-coded.
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(reproduced, copy)
    with xr.open_dataset(copy / "fig3_number.nc") as ds:
        changed = ds.load()
    changed["kinetic_energy"] = changed.kinetic_energy * 2
    os.remove(copy / "fig3_number.nc")
    changed.to_netcdf(copy / "fig3_number.nc")
    assert render_report(claim_metrics(copy), GRIDS["tiny"], "tiny") != (reproduced / "REPORT.md").read_text()
