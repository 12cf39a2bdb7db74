"""`sphere-md reproduce` end to end on the tiny grid: files, a byte-identical --report, doctored data, resume."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import xarray as xr

from sphere_md.cli import main
from sphere_md.studies import evaluate, plan, specs

EXPECTED_PNG = ("fig1_sphere.png", "fig2_radius.png", "fig3_number.png", "fig4_mechanism.png", "fig_gravity_off.png")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    assert main(["reproduce", "--grid", "tiny", "--out", str(out), "--no-progress"]) == 0
    return out


def test_every_file_is_written_and_opens(reproduced):
    names = set(os.listdir(reproduced))
    for png in EXPECTED_PNG:
        assert png in names and os.path.getsize(reproduced / png) > 10_000
    expected_tables = {f"table_{s.name}.nc" for s in specs.studies(plan.TINY)}
    assert expected_tables <= names
    for name in expected_tables | set(evaluate.CHECK_FILES):
        with xr.open_dataset(reproduced / name) as ds:
            assert "reproduce_signature" in ds.attrs
    assert {"REPORT.md", "metrics.json"} <= names


def test_report_rows_carry_computed_verdicts(reproduced):
    report = (reproduced / "REPORT.md").read_text()
    rows = [line for line in report.splitlines() if line.startswith("| ")]
    claim_rows = [r for r in rows if any(r.startswith(f"| {row.claim} |") for row in plan.ROWS)]
    assert len(claim_rows) == len(plan.ROWS)
    for line in claim_rows:
        assert any(f"**{v}" in line for v in ("supported", "contradicted", "inconclusive")), line


def test_report_rerenders_byte_for_byte(reproduced, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(reproduced, copy, ignore=shutil.ignore_patterns("raw"))
    os.remove(copy / "REPORT.md")
    assert main(["reproduce", "--report", str(copy)]) == 0
    assert (copy / "REPORT.md").read_bytes() == (reproduced / "REPORT.md").read_bytes()
    assert (copy / "metrics.json").read_bytes() == (reproduced / "metrics.json").read_bytes()


def test_one_changed_value_changes_the_number_and_the_verdict(reproduced, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(reproduced, copy, ignore=shutil.ignore_patterns("raw"))
    path = copy / "table_radius_latitude.nc"
    with xr.open_dataset(path) as ds:
        table = ds.load()
    # the larger sphere's members get a thousandfold KE: the peak-vs-R slope must turn strongly positive
    big = table.value.values == table.value.values.max()
    ke = table.kinetic_energy.values.copy()
    ke[big] *= 1000.0
    table["kinetic_energy"] = (("member", "time"), ke)
    os.remove(path)
    table.to_netcdf(path)
    assert main(["reproduce", "--report", str(copy)]) == 0
    before = (reproduced / "REPORT.md").read_text().splitlines()
    after = (copy / "REPORT.md").read_text().splitlines()
    key = f"| {next(r.claim for r in plan.ROWS if r.key == 'peak_vs_radius_latitude')} |"
    old, new = (next(line for line in lines if line.startswith(key)) for lines in (before, after))
    assert old != new
    header = next(line for line in after if line.startswith("| claim |")).split(" | ")
    assert "**contradicted**" in new.split(" | ")[header.index("verdict")]
    tables, checks = evaluate.load_folder(copy)
    slope = evaluate.evaluate(tables, checks)["rows"]["none"]["peak_vs_radius_latitude"]["slope"]
    assert slope > 5 and f"{slope:+.3f}" in new


def test_a_continued_run_reuses_the_studies_and_a_foreign_file_is_refused(reproduced, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(reproduced, copy)
    before = {p: os.path.getmtime(copy / p) for p in os.listdir(copy) if p.startswith("table_")}
    assert main(["reproduce", "--grid", "tiny", "--out", str(copy)]) == 0
    out = capsys.readouterr().out
    assert " part " not in out, "a finished study was run again"
    assert before == {p: os.path.getmtime(copy / p) for p in before}
    path = copy / "table_number.nc"
    with xr.open_dataset(path) as ds:
        table = ds.load()
    table.attrs["reproduce_signature"] = table.attrs["reproduce_signature"].replace('"tiny"', '"other"')
    os.remove(path)
    table.to_netcdf(path)
    assert main(["reproduce", "--grid", "tiny", "--out", str(copy)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "table_number.nc" in err[0] and "another grid" in err[0]


def test_report_of_an_empty_folder_is_refused(tmp_path, capsys):
    assert main(["reproduce", "--report", str(tmp_path)]) == 2
    assert "holds no table" in capsys.readouterr().err


def test_tables_split_the_kinetic_energy(reproduced):
    with xr.open_dataset(reproduced / "table_radius_latitude.nc") as t:
        total = (t.rotation + t.free + t.interacting).values
        # float32 storage of each part: the sum equals the KE to float32 rounding
        np.testing.assert_allclose(total, t.kinetic_energy.values, rtol=2e-5, atol=1e-5)


COMMITTED = os.path.join(os.path.dirname(os.path.dirname(__file__)), "docs", "results", "reproduce")


@pytest.mark.skipif(not os.path.exists(os.path.join(COMMITTED, "REPORT.md")), reason="no committed standard grid")
def test_the_committed_report_is_computed_from_the_committed_tables(tmp_path):
    # the standard grid's REPORT.md on main is exactly what its committed tables and checks give
    copy = tmp_path / "committed"
    shutil.copytree(COMMITTED, copy)
    assert main(["reproduce", "--report", str(copy)]) == 0
    assert (copy / "REPORT.md").read_text() == open(os.path.join(COMMITTED, "REPORT.md")).read()
