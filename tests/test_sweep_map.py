"""Sweeps of a user's own problem (stiffopt.sweep_map): rows, resume, errors, Dask."""
import json

import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt import sweep_map
from stiffopt.config import ConfigError
from stiffopt.sweep_results import read_rows


def _problem():
    f = lambda x, u, p: jnp.array([x[1], p["g"] * u[0]])  # noqa: E731
    return so.HybridProblem([so.Phase(f, lambda x, u, p: u @ u, 14, 1.0)], [],
                            lambda x, p: 100.0 * ((x[0] - p["target"]) ** 2 + x[1] ** 2), 2,
                            1, x0=np.zeros(2), params={"g": 1.0, "target": 1.0},
                            duration_cost=lambda d, p: jnp.sum(d))


PROBLEM = _problem()


def solve_one(target, g):
    return so.solve_spatiotemporal(PROBLEM, params={"g": g, "target": target}, progress=False)


def test_rows_are_the_solves_and_a_rerun_solves_nothing(tmp_path):
    tasks = sweep_map.grid(target=[0.5, 1.0], g=[1.0, 2.0])
    assert tasks[1] == {"target": 0.5, "g": 2.0}
    res = sweep_map.run(solve_one, tasks, tmp_path / "o", workers=0, progress=False,
                        echo=lambda *a: None)
    assert res["solved"] == 4 and res["converged"] == 4 and res["failed"] == 0
    rows = sorted(read_rows(tmp_path / "o" / "results.parquet"), key=lambda r: r["task"])
    for r, t in zip(rows, tasks):
        sol = solve_one(**t)
        assert (r["target"], r["g"]) == (t["target"], t["g"])
        assert r["J"] == pytest.approx(sol.cost, rel=1e-12) and r["status"] == "CONVERGED"
        np.testing.assert_allclose(r["durations"], sol.durations, rtol=1e-12)
    # only the first task compiled (the numbers reach the problem as params)
    assert rows[0]["compiles"] > 0 and all(r["compiles"] == 0 for r in rows[1:])
    again = sweep_map.run(solve_one, tasks, tmp_path / "o", workers=0, progress=False,
                          echo=lambda *a: None)
    assert again["skipped"] == 4 and again["solved"] == 0


def _fails_at_two(target, g):
    if g == 2.0:
        raise RuntimeError("no robot here")
    return {"J": float(target * g), "status": "CONVERGED", "vector": np.arange(2.0)}


def test_a_failed_task_is_an_error_row_and_retry_solves_it_again(tmp_path):
    tasks = sweep_map.grid(target=[0.5], g=[1.0, 2.0])
    res = sweep_map.run(_fails_at_two, tasks, tmp_path / "o", workers=0, progress=False,
                        echo=lambda *a: None)
    assert res["failed"] == 1 and res["solved"] == 1
    rows = {r["g"]: r for r in read_rows(tmp_path / "o" / "results.parquet")}
    assert rows[2.0]["status"] == "ERROR" and "no robot here" in rows[2.0]["error"]
    assert rows[1.0]["vector"] == [0.0, 1.0] and rows[1.0]["J"] == 0.5
    csv = (tmp_path / "o" / "results.csv").read_text()
    assert "RuntimeError: no robot here" in csv
    retry = sweep_map.run(_fails_at_two, tasks, tmp_path / "o", workers=0, progress=False,
                          echo=lambda *a: None, retry_failed=True)
    assert retry["skipped"] == 1 and retry["failed"] == 1


def _status_enum(target, g):
    if g == 2.0:
        raise RuntimeError("no robot here")
    return {"J": 1.0, "status": so.Status.CONVERGED}


def test_a_status_enum_is_stored_as_its_name_and_row_columns_are_reserved(tmp_path):
    """A Status in the results mixed ints and 'ERROR' in one column and the table write
    failed after every solve; an input named `key` replaced the row's hash and a re-run
    never resumed (session 35's review)."""
    tasks = sweep_map.grid(target=[0.5], g=[1.0, 2.0])
    res = sweep_map.run(_status_enum, tasks, tmp_path / "o", workers=0, progress=False,
                        echo=lambda *a: None)
    assert res["converged"] == 1 and res["failed"] == 1
    rows = {r["g"]: r for r in read_rows(tmp_path / "o" / "results.parquet")}
    assert rows[1.0]["status"] == "CONVERGED" and rows[2.0]["status"] == "ERROR"
    with pytest.raises(ConfigError, match=r"\['key'\] are names of the row's own columns"):
        sweep_map.run(_status_enum, [{"key": 1.0}], tmp_path / "p", workers=0)
    row = sweep_map.run_one(lambda g: {"worker": "me"}, {"task": 0, "key": "k",
                                                         "inputs": {"g": 1.0}})
    assert row["status"] == "ERROR" and "row's own columns" in row["error"]


def test_bad_arguments_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ConfigError, match="inputs"):
        sweep_map.run(solve_one, [], tmp_path / "o", workers=0)
    with pytest.raises(ConfigError, match="repeats task 0"):
        sweep_map.run(solve_one, [{"target": 1.0, "g": 1.0}] * 2, tmp_path / "o", workers=0)
    with pytest.raises(ConfigError, match="solve_one: expected a callable"):
        sweep_map.run(3, [{"g": 1.0}], tmp_path / "o", workers=0)
    with pytest.raises(ValueError, match="grid: g: expected a list"):
        sweep_map.grid(g=1.0)
    sweep_map.run(_fails_at_two, [{"target": 1.0, "g": 1.0}], tmp_path / "o", workers=0,
                  progress=False, echo=lambda *a: None)
    assert json.loads((tmp_path / "o" / "sweep_map.json").read_text())["solve_one"].endswith(
        "_fails_at_two")
    with pytest.raises(ConfigError, match="another function"):
        sweep_map.run(solve_one, [{"target": 1.0, "g": 1.0}], tmp_path / "o", workers=0)


def test_a_local_cluster_gives_the_in_process_rows(tmp_path):
    import cloudpickle
    import sys
    cloudpickle.register_pickle_by_value(sys.modules[__name__])    # workers lack tests/
    tasks = sweep_map.grid(target=[0.5, 1.0], g=[1.5])
    local = sweep_map.run(solve_one, tasks, tmp_path / "a", workers=0, progress=False,
                          echo=lambda *a: None)
    dask = sweep_map.run(solve_one, tasks, tmp_path / "b", workers=1, progress=False,
                         echo=lambda *a: None)
    assert local["converged"] == dask["converged"] == 2
    a = {r["key"]: r for r in read_rows(tmp_path / "a" / "results.parquet")}
    b = {r["key"]: r for r in read_rows(tmp_path / "b" / "results.parquet")}
    assert set(a) == set(b)
    for k in a:
        assert a[k]["J"] == b[k]["J"] and b[k]["worker"] != "local"
