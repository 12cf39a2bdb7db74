"""sphere_md.studies.pool: same-shape jobs form one group, the costliest group first; a part run by a worker
process writes the same numbers as the part run in this process."""

from __future__ import annotations

import os

import numpy as np
import pytest
import xarray as xr

from sphere_md import checkpoint as ckpt
from sphere_md.studies import pool, runner, specs


def _job(cost, key):
    return pool.Job(os.getpid, (), cost, key)


def test_groups_keep_a_key_together_costliest_first():
    jobs = [_job(5e7, "a"), _job(1e7, "b"), _job(5e7, "a"), _job(4e7, "c"), _job(3e7, "d"), _job(1e7, "b")]
    assert pool.groups(jobs) == [[0, 2], [3], [4], [1, 5]]


def test_the_shape_key_ignores_traced_leaves_and_sees_static_choices():
    base = specs.Part((("ablation", "none"),), (5.0, 10.0), (100,), 4, 1000, 2e-3, 100)
    same = specs.Part((("ablation", "none"), ("gamma_n", 12.5), ("gravity", 0.0)), (7.0, 9.0), (100,), 4, 3000,
                      2e-3, 100, band_width=7.85)
    other = specs.Part((("ablation", "no-connection"),), (5.0, 10.0), (100,), 4, 1000, 2e-3, 100)
    fewer = specs.Part((("ablation", "none"),), (5.0,), (100,), 4, 1000, 2e-3, 100)
    assert pool.part_shape_key(base) == pool.part_shape_key(same)
    assert pool.part_shape_key(base) != pool.part_shape_key(other)
    assert pool.part_shape_key(base) != pool.part_shape_key(fewer)
    assert pool.part_cost(base) == 8 * 100 * 1000


def test_one_worker_runs_in_this_process_and_a_group_in_one_other():
    jobs = [_job(1.0, "a"), _job(2.0, "b"), _job(1.0, "a")]
    usage = []
    assert pool.run(jobs, 1, usage) == [os.getpid()] * 3
    assert len(usage[0].busy) == 1
    pids = pool.run(jobs, 2, usage)
    assert os.getpid() not in pids and pids[0] == pids[2]
    assert len(usage[1].busy) == len(set(pids)) and usage[1].span >= max(usage[1].busy)


def test_fresh_workers_give_each_group_a_new_process():
    jobs = [_job(3.0, "a"), _job(2.0, "b"), _job(3.0, "a"), _job(1.0, "c")]
    usage = []
    pids = pool.run(jobs, 2, usage, fresh=True)
    assert os.getpid() not in pids and pids[0] == pids[2]
    assert len({pids[0], pids[1], pids[3]}) == 3
    assert len(usage[0].busy) == 3 and usage[0].workers == 2 and "3 processes, 2 at a time" in usage[0].line()


def test_a_part_run_by_a_worker_equals_the_part_run_here(tmp_path):
    part = specs.Part((("ablation", "none"),), (5.0,), (8,), 2, 60, 2e-3, 20)
    here, there = str(tmp_path / "here.nc"), str(tmp_path / "there.nc")
    pool.run([pool.Job(runner.run_part_job, (part.to_dict(), here, "sig"), 1.0, "a")], 1)
    pool.run([pool.Job(runner.run_part_job, (part.to_dict(), there, "sig"), 1.0, "a"),
              pool.Job(os.getpid, (), 1.0, "b")], 2)
    with xr.open_dataset(here) as a, xr.open_dataset(there) as b:
        assert a.attrs["status"] == b.attrs["status"] == "complete"
        for name in ("kinetic_energy", "theta", "phi", "v_theta", "v_phi", "dissipated_energy"):
            np.testing.assert_array_equal(a[name].values, b[name].values)


def test_an_error_in_a_worker_reaches_the_caller():
    with pytest.raises(FileNotFoundError):
        pool.run([pool.Job(os.stat, ("/nonexistent/file",), 1.0, "a"), _job(1.0, "b")], 2)


def test_reproduce_refuses_no_workers_with_one_line(tmp_path, capsys):
    from sphere_md.cli import main

    assert main(["reproduce", "--grid", "tiny", "--out", str(tmp_path / "out"), "--jobs", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--jobs 0" in err[0] and "at least 1" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_mechanism_grid_runs_its_parts_then_its_model_checks_on_fresh_workers(tmp_path, monkeypatch):
    """The mechanism grids on --jobs workers: first every part (each group on a new process), then the per-model
    checks of the models whose files are missing (the switch-on needs the first study's sweep), then the paper's."""
    from sphere_md.studies import ablation_checks, plan, reproduce

    grid = plan.GRIDS["tiny-mechanism"]
    calls = []
    monkeypatch.setattr(pool, "run", lambda jobs, workers, usage=None, fresh=False: (
        calls.append(([j.key for j in jobs], workers, fresh)), usage.append(pool.Usage((1.0,), 1.0, workers))))
    out = str(tmp_path)
    for kind in ablation_checks.MODEL_CHECK_KINDS[:-1]:          # the correct model's checks are there already
        open(ablation_checks.check_path(out, kind, "none"), "w").close()
    reproduce._parallel_isolated(grid, specs.studies(grid), out, False, 2)
    (parts, workers, fresh), (checks, _, fresh_checks) = calls
    assert workers == 2 and fresh and fresh_checks
    assert parts and all(key[0] == "part" for key in parts)
    assert len(parts) == sum(len(s.parts) for s in specs.studies(grid))
    assert [key for key in checks if key[0] == "model"] == [("model", c) for c in grid.ablations]
    assert {key[1] for key in checks if key[0] == "check"} == set(reproduce.pending_checks(grid, out))


def test_a_stopped_mechanism_run_publishes_the_tables_of_its_finished_studies_only(tmp_path, monkeypatch):
    """A run stopped in its pool of parts has no tables: publishing builds those of the studies whose parts all
    finished, from their files, and runs nothing."""
    from sphere_md.studies import plan, reproduce

    grid = plan.GRIDS["tiny-mechanism"]
    studies = specs.studies(grid)
    done = {studies[0].name, studies[3].name}
    monkeypatch.setattr(runner, "pending_parts", lambda g, study, out: [] if study.name in done else ["a part"])
    monkeypatch.setattr(runner, "_complete_table", lambda g, study, out: None)
    built = []
    monkeypatch.setattr(runner, "run_study", lambda g, study, out, log=None, isolate=False: built.append(study.name))
    assert reproduce.assemble_finished(grid, str(tmp_path)) == [s.name for s in studies if s.name in done]
    assert built == [s.name for s in studies if s.name in done]


def test_a_failed_checkpoint_with_members_running_is_not_a_finished_part():
    """Sweeps before session 20 marked a checkpoint "failed" once one member's guard fired: such a file is continued
    (as running), while a failed file whose members all ended is a result."""
    def part_file(status, members):
        return xr.Dataset({"member_status": (("radius", "n", "replica"), np.array(members, dtype=object).reshape(
            1, 1, -1))}, attrs={"status": status, "kind": "sweep"})

    stopped = part_file("failed: 1 of 3 members stopped by a guard", ["failed: overlap at step 5", "running",
                                                                       "running"])
    ended = part_file("failed: 1 of 3 members stopped by a guard", ["failed: overlap at step 5", "complete",
                                                                     "complete"])
    assert ckpt.members_ran_on(stopped) and not runner._finished(stopped)
    assert not ckpt.members_ran_on(ended) and runner._finished(ended)
    assert runner._finished(part_file("complete", ["complete"] * 3))
    assert not runner._finished(part_file("running", ["failed: overlap at step 5", "running", "running"]))


def test_the_mechanism_figure_takes_a_sweep_that_ended_early(tmp_path):
    """Every member of an ablation's sweep stopped by its guards: its table has fewer records than the correct
    model's, and the figure draws it up to its end."""
    from sphere_md.studies import plan, reproduce

    grid = plan.GRIDS["tiny-mechanism"]

    def table(n_time, seed):
        values = np.repeat(np.asarray(grid.radii, float), 2)
        ke = np.random.default_rng(seed).uniform(1.0, 2.0, (values.size, n_time))
        return xr.Dataset({"value": ("member", values), "kinetic_energy": (("member", "time"), ke)},
                          coords={"time": np.arange(n_time, dtype=float)})

    tables = {plan.radius_study_name("latitude"): table(9, 0),
              plan.radius_study_name("latitude", grid.ablations[0]): table(4, 1)}
    reproduce.mechanism_figure(str(tmp_path), tables, grid)
    assert (tmp_path / "mechanism_ke.png").stat().st_size > 0
