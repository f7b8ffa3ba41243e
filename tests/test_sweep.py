"""stiffopt sweep: expansion, validation, Dask against in-process, resume, failed tasks.

The tasks use N = 100 RK4 steps, the quick swing's structure (tests/test_experiments.py
compiles it in the same session; the Dask workers load it from the persistent cache)."""
import os

import numpy as np
import pytest

from stiffopt import cli, sweep, sweep_tasks
from stiffopt.config import ConfigError
from stiffopt.sweep_results import read_rows

BASE = "[task]\nN = 100\nd_start = 0.42\n"
SIX = BASE + "[sweep]\nkappa = {start = 700, stop = 850, num = 3}\nd_target = [0.44, 0.46]\n"


def _write(tmp_path, text, name="tasks.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _run(path, out, **kw):
    return sweep.run(path, out, progress=False, echo=lambda *a: None, **kw)


def _by_key(out):
    return {r["key"]: r for r in read_rows(out / "results.parquet")}


def test_grid_and_zip_expansion():
    spec = {"task": {"N": 100}, "sweep": {"kappa": {"start": 500, "stop": 1000, "num": 3},
                                          "d_target": [0.40, 0.45, 0.50]}}
    grid = sweep.expand(spec)
    assert [tuple(t["inputs"].values()) for t in grid] == [
        (k, d) for k in (500.0, 750.0, 1000.0) for d in (0.40, 0.45, 0.50)]   # first slowest
    assert grid[4]["config"] == {"task": {"N": 100, "d_target": 0.45},
                                 "actuator": {"kappa": 750.0}}
    zipped = sweep.expand(dict(spec, sweep=dict(spec["sweep"], mode="zip")))
    assert [tuple(t["inputs"].values()) for t in zipped] == [
        (500.0, 0.40), (750.0, 0.45), (1000.0, 0.50)]
    # a task's key is the hash of its configuration: the same task in both expansions
    assert zipped[1]["key"] == grid[4]["key"] and len({t["key"] for t in grid}) == 9
    # a range's points as written: linspace's 0.44000000000000006 was stored and hashed
    points = sweep.expand({"sweep": {"d_target": {"start": 0.40, "stop": 0.48, "num": 5}}})
    assert [t["inputs"]["d_target"] for t in points] == [0.40, 0.42, 0.44, 0.46, 0.48]
    # dotted keys (nested or quoted), multi-start over T, integer ranges
    other = sweep.expand({"sweep": {"temporal": {"tol": [1e-4, 1e-5]}, "actuator.B": [0.03],
                                    "T": [0.7, 0.9], "N": {"start": 50, "stop": 100, "num": 2}}})
    assert len(other) == 8 and list(other[0]["inputs"]) == ["temporal.tol", "actuator.B", "T", "N"]
    assert other[-1]["config"] == {"temporal": {"tol": 1e-5}, "actuator": {"B": 0.03},
                                   "task": {"T": 0.9, "N": 100}}
    assert [t["config"]["task"]["N"] for t in other[:2]] == [50, 100]


BAD = [
    (BASE, "needs a [sweep] table"),
    (BASE + "[sweep]\nbogus = [1]\n", "sweep.bogus: unknown key"),
    (BASE + "[sweep]\nkappa = []\n", "sweep.kappa"),
    (BASE + "[sweep]\nkappa = 700\n", "sweep.kappa"),
    (BASE + "[sweep]\nkappa = {start = 1, stop = 2}\n", "missing num"),
    (BASE + "[sweep]\nkappa = {start = 1, stop = 2, num = 0}\n", "sweep.kappa.num"),
    (BASE + "[sweep]\nkappa = {start = 1, stop = inf, num = 2}\n", "sweep.kappa.stop"),
    (BASE + "[sweep]\nkappa = [700, -1.0]\n", "actuator.kappa: value -1.0"),
    (BASE + "[sweep]\nd_target = [0.44, nan]\n", "task.d_target"),
    (BASE + "[sweep]\nB = [0.2]\n", "actuator.C"),
    (BASE + "[sweep]\nQT = [[1.0, 2.0]]\n", "cost.QT"),
    (BASE + "[sweep]\ntol = [1e-3]\n", "ambiguous"),
    (BASE + "[sweep]\nmode = 'cartesian'\nkappa = [700]\n", "sweep.mode"),
    (BASE + "[sweep]\nmode = 'zip'\nkappa = [700, 800]\nd_target = [0.44]\n", "lengths"),
    (BASE + "[sweep]\nintegrator = {start = 0, stop = 1, num = 2}\n", "numeric"),
    (BASE + "[sweep]\nN = {start = 50, stop = 100, num = 4}\n", "integers"),
    (BASE + "[sweep]\nkappa = [700, 700]\n", "repeats task 1"),
    ("[task]\nN = 0\n[sweep]\nkappa = [700]\n", "task.N"),
    ("[task\n", "not valid TOML"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_bad_tasks_file_is_one_line_exit_2_before_anything_runs(tmp_path, capsys, text, match):
    out = tmp_path / "out"
    assert cli.main(["sweep", str(_write(tmp_path, text)), "--out", str(out), "--workers",
                     "0", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("stiffopt: error: ") and err.count("\n") == 1 and match in err
    assert not out.exists()


@pytest.mark.parametrize("flags,match", [(["--workers", "-1"], "--workers"),
                                         (["--scheduler", "localhost"], "--scheduler"),
                                         (["--chunk", "0"], "--chunk")])
def test_bad_run_arguments_exit_2(tmp_path, capsys, flags, match):
    assert cli.main(["sweep", str(_write(tmp_path, SIX)), "--out", str(tmp_path / "o"),
                     "--quiet"] + flags) == 2
    assert match in capsys.readouterr().err
    with pytest.raises(ConfigError, match="does not exist"):
        _run(tmp_path / "missing.toml", tmp_path / "o", workers=0)


@pytest.fixture(scope="module")
def six_in_process(tmp_path_factory):
    d = tmp_path_factory.mktemp("six")
    path = _write(d, SIX)
    assert cli.main(["sweep", str(path), "--out", str(d / "w0"), "--workers", "0",
                     "--quiet"]) == 0
    return path, d / "w0"


def test_in_process_rows_and_no_recompile_across_kappa(six_in_process):
    _, out = six_in_process
    rows = read_rows(out / "results.parquet")
    assert sorted(r["task"] for r in rows) == list(range(6))
    assert all(r["status"] == "CONVERGED" and r["error"] == "" for r in rows)
    assert {(r["kappa"], r["d_target"]) for r in rows} == {
        (k, d) for k in (700.0, 775.0, 850.0) for d in (0.44, 0.46)}
    for r in rows:
        assert r["final_error_m"] < 0.01 and r["durations"] == [r["T_f"]]
        if r["structure_task"] > 1:      # every number is traced: nothing compiles again
            assert r["compiles"] == 0
    # the CSV holds the same rows; lists as JSON
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 7 and "durations" in lines[0] and '"[0.' in lines[1]


def test_local_cluster_of_two_equals_in_process_and_compiles_once_per_worker(
        six_in_process, tmp_path):
    path, w0 = six_in_process
    res = _run(path, tmp_path / "w2", workers=2, chunk=1)
    assert res["solved"] == 6 and res["failed"] == 0
    local, dask = _by_key(w0), _by_key(tmp_path / "w2")
    assert local.keys() == dask.keys()
    for k, r in dask.items():
        assert r["status"] == local[k]["status"]
        for c in ("J", "T_f", "final_error_m"):
            assert r[c] == pytest.approx(local[k][c], rel=1e-9, abs=1e-12)
        assert r["pid"] != os.getpid() and r["worker"] in ("0", "1")
    for w in {r["worker"] for r in dask.values()}:
        mine = sorted((r for r in dask.values() if r["worker"] == w),
                      key=lambda r: r["structure_task"])
        assert [r["structure_task"] for r in mine] == list(range(1, len(mine) + 1))
        assert mine[0]["compiles"] > 0                       # a fresh process compiles once
        assert all(r["compiles"] == 0 for r in mine[1:])     # ... and never again


def _sigint_disposition():
    import signal
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_the_local_clusters_workers_ignore_ctrl_c_and_the_sweep_process_does_not():
    """Ctrl-C reaches the whole process group: each worker printed tracebacks of its
    interrupted task and of cancelled RPCs after the sweep's own one line (session 34).
    The workers start with SIGINT ignored; the sweep process keeps its handler."""
    import signal

    from dask.distributed import Client

    from stiffopt.sweep import local_cluster
    before = signal.getsignal(signal.SIGINT)
    cluster = local_cluster(1)
    try:
        assert signal.getsignal(signal.SIGINT) is before
        with Client(cluster) as client:
            assert client.submit(_sigint_disposition, pure=False).result() is True
    finally:
        cluster.close()


def test_second_run_solves_nothing(six_in_process, capsys):
    path, out = six_in_process
    before = (out / "results.parquet").read_bytes()
    res = _run(path, out, workers=0)
    assert (res["solved"], res["skipped"]) == (0, 6)
    assert (out / "results.parquet").read_bytes() == before


def test_interrupted_sweep_keeps_finished_rows_and_resumes(tmp_path, monkeypatch):
    path = _write(tmp_path, BASE + "[sweep]\nkappa = [700, 775, 850]\n")
    out = tmp_path / "out"
    real, done = sweep_tasks.run_task, []

    def interrupted_after_one(task, replay=False):
        if done:
            raise KeyboardInterrupt
        done.append(task["key"])
        return real(task, replay)

    monkeypatch.setattr(sweep_tasks, "run_task", interrupted_after_one)
    with pytest.raises(KeyboardInterrupt):
        _run(path, out, workers=0)
    assert list(_by_key(out)) == done
    monkeypatch.setattr(sweep_tasks, "run_task", real)
    res = _run(path, out, workers=0)
    assert (res["solved"], res["skipped"]) == (2, 1) and len(_by_key(out)) == 3


def test_failed_task_writes_an_error_row_and_the_sweep_goes_on(tmp_path, capsys, monkeypatch):
    # the build of one task raises inside the worker (the configuration itself is valid:
    # a bar too close for the links is refused by the validation before anything runs)
    real_build = sweep_tasks.build

    def build(cfg):
        if cfg["robot"]["l2"] == 0.40:
            raise ValueError("d: expected a bar distance in (0.06, 0.86) m (the test's)")
        return real_build(cfg)
    monkeypatch.setattr(sweep_tasks, "build", build)
    path = _write(tmp_path, BASE + "[sweep]\nmode = 'zip'\nl2 = [0.40, 0.46]\n"
                                   "d_start = [0.30, 0.42]\n")
    out = tmp_path / "out"
    res = _run(path, out, workers=0)
    assert (res["solved"], res["failed"], res["converged"]) == (1, 1, 1)
    assert res["statuses"] == {"CONVERGED": 1, sweep_tasks.ERROR: 1}
    bad, good = sorted(read_rows(out / "results.parquet"), key=lambda r: r["task"])
    assert bad["status"] == sweep_tasks.ERROR and "bar distance" in bad["error"]
    assert bad["J"] is None and bad["l2"] == 0.40 and bad["d_start"] == 0.30
    assert good["status"] == "CONVERGED" and np.isfinite(good["J"])
    csv = (out / "results.csv").read_text()
    assert "ERROR" in csv and "bar distance" in csv
    # a re-run skips both; --retry-failed solves the failed one again
    assert _run(path, out, workers=0)["skipped"] == 2
    again = _run(path, out, workers=0, retry_failed=True)
    assert (again["skipped"], again["failed"]) == (1, 1)
    rows = _by_key(out)
    assert len(rows) == 2 and rows[bad["key"]]["status"] == sweep_tasks.ERROR
    assert rows[bad["key"]]["task_time_s"] != bad["task_time_s"]     # the row was replaced
    # the command line says so even with --quiet, and exits with its own status
    assert cli.main(["sweep", str(path), "--out", str(out), "--workers", "0", "--quiet",
                     "--retry-failed"]) == cli.SWEEP_FAILED
    assert "1 of 1 tasks failed" in capsys.readouterr().err


def test_a_task_that_does_not_converge_is_counted_apart(tmp_path, capsys):
    """A solve that returns at its iteration cap is solved, not converged: the summary
    counts it under its status."""
    path = _write(tmp_path, BASE + "[temporal]\noptimize = false\n[solver]\nmax_iter = 2\n"
                                   "[sweep]\nkappa = [700]\n")
    res = _run(path, tmp_path / "out", workers=0)
    assert res["solved"] == 1 and res["converged"] == 0 and res["failed"] == 0
    assert sum(res["statuses"].values()) == 1 and "CONVERGED" not in res["statuses"]


def test_another_tasks_file_into_the_same_folder_is_refused(six_in_process, tmp_path):
    """Resuming takes the same tasks file; another one's rows would mix with the first's
    under the same task numbers."""
    import shutil
    _, w0 = six_in_process
    out = tmp_path / "copy"
    shutil.copytree(w0, out)
    other = _write(tmp_path, BASE + "[sweep]\nd_target = [0.50]\n", "other.toml")
    with pytest.raises(ConfigError, match="holds the results of another tasks file"):
        _run(other, out, workers=0)
