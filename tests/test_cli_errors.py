"""Issue 14, items 5-10: bad paths and files fail up front with one line (exit 2), internal
faults exit 1 with a logged traceback, every write is atomic, benchmarks write into --out."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from stiffopt import Status, cli, cli_simulate, config, io, plots, report
from stiffopt.errors import InputError
from stiffopt.experiments import brachiation as bx
from stiffopt.experiments import swing
from stiffopt.solution import Solution

ROOT = Path(__file__).resolve().parent.parent


def _one_line_error(capsys, *must):
    err = capsys.readouterr().err
    assert err.startswith("stiffopt: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for m in must:
        assert m in err, err
    return err


def _blocked(tmp_path):
    """A path that cannot be a folder (its parent is a regular file), even for root."""
    f = tmp_path / "a_file"
    f.write_text("x")
    return f / "out"


def _never(*a, **k):
    raise AssertionError("the solve ran before the output folder was checked")


def test_solve_into_unwritable_out_fails_before_solving(tmp_path, capsys, monkeypatch):
    import stiffopt.solver
    import stiffopt.temporal
    monkeypatch.setattr(stiffopt.solver, "solve", _never)
    monkeypatch.setattr(stiffopt.temporal, "solve_spatiotemporal", _never)
    out = _blocked(tmp_path)
    assert cli.main(["solve", "brachiation", "--N", "20", "--out", str(out)]) == 2
    _one_line_error(capsys, "--out", str(out))


def test_reproduce_into_impossible_out_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(report.RUNNERS, "swing", _never)
    assert cli.main(["reproduce", "swing", "--quick", "--out", str(_blocked(tmp_path))]) == 2
    _one_line_error(capsys, "--out")


def _fake_swing_solution(N=20, T=0.8, problem=None):
    """A stand-in solution of the swing's sizes; with ``problem`` held at its first state
    (replay refuses a solution of another start)."""
    t = np.linspace(0.0, T, N + 1)
    x = np.zeros((N + 1, 8))
    if problem is not None:
        from stiffopt.phases import initial_state
        x[:] = np.asarray(initial_state(problem, problem.data()), dtype=float)
    return Solution(x=(x,), u=(np.zeros((N, 2)),),
                    gains=(np.zeros((N, 2, 8)),), t=(t,), durations=np.array([T]), cost=1.0,
                    cost_terms={}, status=Status.MAX_ITERATIONS, message="", iterations=1, history=[],
                    beta=None, params={}, info={})


def _saved(tmp_path):
    d = tmp_path / "run"
    io.save_solution(d, _fake_swing_solution())
    return d


@pytest.mark.parametrize("which,content,what", [
    ("solution.npz", b"not a zip archive", "not a readable solution archive"),
    ("solution.npz", None, "not a readable solution archive"),       # truncated to half
    ("solution.json", b"{ broken", "not a readable solution file"),
    ("solution.json", b"[1, 2]", "expected a JSON object"),
    ("solution.json", b'{"num_phases": 1, "status": "NOPE", "cost": 1, "iterations": 1}',
     "NOPE"),
    ("solution.json", b'{"num_phases": 3, "status": "CONVERGED", "cost": 1, "iterations": 1}',
     "missing"),
])
def test_corrupt_saved_files_name_the_file_and_exit_2(tmp_path, capsys, which, content, what):
    d = _saved(tmp_path)
    f = d / which
    f.write_bytes(content if content is not None else f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(InputError, match=re.escape(what)):
        io.load(d)
    assert cli.main(["export", str(d)]) == 2
    _one_line_error(capsys, str(d / which))


def test_simulate_works_on_a_folder_written_by_reproduce_swing(tmp_path, capsys, monkeypatch):
    """`reproduce swing` writes task.toml; `simulate DIR` rebuilds the problem from it."""
    settings = {"N": 20, "integrator": "rk4", "d_start": bx.D_START, "d_target": bx.D_TARGET,
                "T_nominal": bx.T_NOMINAL, "QT": list(bx.QT), "R1": list(bx.R1), "R2": bx.R2}
    sol = _fake_swing_solution(problem=bx.swing_problem(N=20, integrator="rk4"))
    monkeypatch.setattr(swing, "run_swing", lambda **k: {
        "results": {"settings": settings, "T_f": 0.8}, "solution": sol,
        "problem": bx.swing_problem(N=20, integrator="rk4")})
    for name in ("save", "swing_figure", "cost_curve_figure", "swing_animation"):
        monkeypatch.setattr(report.plots, name, lambda *a, **k: None)
    monkeypatch.setattr(report, "rows_swing", lambda res: [])
    d = tmp_path / "swing"
    assert cli.main(["reproduce", "swing", "--quick", "--out", str(d)]) == 0
    prob, _, _ = config.build(config.load_toml(d / "task.toml"))
    ref = bx.swing_problem(N=20, integrator="rk4")
    assert [ph.num_steps for ph in prob.phases] == [20] and prob.integrator == "rk4"
    for k in ("QT", "R1", "R2"):
        np.testing.assert_array_equal(prob.params[k], ref.params[k])
    assert cli.main(["simulate", str(d), "--quiet"]) == 0
    assert json.loads((d / "simulate.json").read_text())["final_error_m"] > 0
    (d / "task.toml").unlink()
    assert cli.main(["simulate", str(d)]) == 2
    _one_line_error(capsys, "task.toml", "reproduce swing")


def test_internal_error_exits_1_with_traceback_logged(tmp_path, capsys, monkeypatch):
    def boom(cfg):
        raise ValueError("internal shape mismatch (3,) vs (4,)")
    monkeypatch.setattr(config, "build", boom)
    out = tmp_path / "o"
    assert cli.main(["solve", "brachiation", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    log = out / "stiffopt-error.log"
    assert err.count("\n") == 1 and "internal error" in err and str(log) in err
    assert "Traceback" in log.read_text() and "boom" in log.read_text()


def test_bad_input_stays_exit_2_and_a_config_error_is_an_input_error(tmp_path, capsys):
    assert issubclass(config.ConfigError, InputError) and issubclass(InputError, ValueError)
    assert cli.main(["simulate", str(tmp_path), "--push", "1:2"]) == 2
    _one_line_error(capsys)


@pytest.mark.parametrize("push", ["1:2", "0.2:-0.1:0:5", "nan:0.1:0:5", "0.2:0.1:0:nan",
                                  "-1:0.1:0:5", "0.2:0:0:5"])
def test_a_push_that_would_never_act_is_refused(push):
    with pytest.raises(InputError, match="--push"):
        cli_simulate.parse_push(push)
    assert cli_simulate.parse_push("0.2:0.1:3:-5") == (0.2, 0.1, 3, -5.0)


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    f = tmp_path / "r.json"
    io.write_json(f, {"a": 1})

    def half(fh):
        fh.write(b'{"a": ')
        raise RuntimeError("disk full")
    with pytest.raises(RuntimeError):
        io.atomic_write(f, half)
    assert json.loads(f.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_figure_save_is_atomic(tmp_path, monkeypatch):
    png = tmp_path / "fig.png"
    plots.save(plots.plt.figure(), png)
    good = png.read_bytes()
    assert good.startswith(b"\x89PNG")
    fig = plots.plt.figure()

    def fail(path, **k):
        Path(path).write_bytes(b"\x89PNG half")
        raise RuntimeError("interrupted")
    monkeypatch.setattr(fig, "savefig", fail)
    with pytest.raises(RuntimeError):
        plots.save(fig, png)
    assert png.read_bytes() == good and [p.name for p in tmp_path.iterdir()] == ["fig.png"]


WRITES = re.compile(r"\.write_text\(|\.write_bytes\(|open\([^)]*['\"][wa]b?['\"]|savefig\(path"
                    r"|\.save\(path")


SOURCES = sorted(str(p.relative_to(ROOT)) for p in [*ROOT.glob("stiffopt/**/*.py"),
                                                     *ROOT.glob("benchmarks/**/*.py")]
                 if p.name != "io.py")


@pytest.mark.parametrize("src", SOURCES)
def test_no_direct_writes_outside_the_atomic_helper(src):
    text = (ROOT / src).read_text()
    assert not WRITES.findall(text), f"{src} writes a file without stiffopt.io.atomic_write"


def test_benchmark_documents_refresh_committed_copies_only_on_request(tmp_path):
    out, committed = tmp_path / "out" / "RESULTS.md", tmp_path / "RESULTS.md"
    committed.write_text("old")
    assert io.write_outputs("new", out, committed, update=False) == [out]
    assert committed.read_text() == "old" and out.read_text() == "new"
    io.write_outputs("newer", out, committed, update=True)
    assert committed.read_text() == "newer"
    for script in ("run.py", "discretization.py"):
        text = (ROOT / "benchmarks" / script).read_text()
        assert "--update-docs" in text and "a.update_docs" in text


def test_bench_finds_the_checkout_or_says_how(tmp_path, capsys, monkeypatch):
    assert cli.find_repo(ROOT / "tests") == ROOT
    with pytest.raises(InputError, match="--repo"):
        cli.find_repo(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["bench", "--quick", "--out", str(tmp_path / "b")]) == 2
    _one_line_error(capsys, "--repo")
    assert cli.main(["bench", "--repo", str(tmp_path), "--out", str(tmp_path / "b")]) == 2
    _one_line_error(capsys, "--repo")


def _solved_folder(tmp_path, **task):
    """A saved (fake) solution of the swing task ``task`` (N 20) with its task.toml: held at
    the task's first state (replay refuses a solution of another start)."""
    cfg = config.validate({"task": {"N": 20, **task}})
    import dataclasses
    prob = config.build(cfg)[0]
    sol = dataclasses.replace(_fake_swing_solution(problem=prob), params=prob.params)
    d = tmp_path / "solved"
    io.save_solution(d, sol)
    config.write_task(d / "task.toml", cfg)
    return d


def test_simulate_refuses_a_task_file_that_does_not_describe_the_solution(tmp_path, capsys):
    """A task.toml copied from another folder re-simulated the solution on another robot or
    grid and reported its errors as the solution's (session 34's review); a push that
    starts after the simulated movement never acts and is refused; the pushes are recorded
    as numbers."""
    d = _solved_folder(tmp_path)
    assert cli.main(["simulate", str(d), "--quiet", "--push", "0.3:0.05:2:5.0"]) == 0
    assert json.loads((d / "simulate.json").read_text())["pushes"] == [[0.3, 0.05, 2, 5.0]]
    # --out: the results go there, the solution's folder is left as it was
    before = sorted(p.name for p in d.iterdir())
    other = tmp_path / "elsewhere"
    assert cli.main(["simulate", str(d), "--quiet", "--out", str(other)]) == 0
    assert sorted(p.name for p in other.iterdir()) == ["simulate.json", "simulate.png"]
    assert sorted(p.name for p in d.iterdir()) == before
    assert json.loads((other / "simulate.json").read_text())["pushes"] == []
    config.write_task(d / "task.toml", {"task": {"N": 20, "d_target": 0.5}})
    assert cli.main(["simulate", str(d)]) == 2
    _one_line_error(capsys, "task.toml", "does not describe the solution", "target")
    config.write_task(d / "task.toml", {"task": {"N": 30}})
    assert cli.main(["simulate", str(d)]) == 2
    _one_line_error(capsys, "[30] steps per phase", "[20] steps")
    config.write_task(d / "task.toml", {"task": {"N": 20}})
    assert cli.main(["simulate", str(d), "--push", "5:0.05:2:5"]) == 2
    _one_line_error(capsys, "--push", "never act")


def test_export_refuses_a_folder_as_output_and_a_rate_beyond_its_row_limit(tmp_path, capsys):
    d = _saved(tmp_path)
    assert cli.main(["export", str(d), "--output", str(d)]) == 2
    _one_line_error(capsys, "--output", "is a folder")
    assert cli.main(["export", str(d), "--rate", "1e9"]) == 2
    _one_line_error(capsys, "--rate", "rows")


def test_export_reads_a_solution_saved_under_another_name(tmp_path, capsys):
    """save_solution(DIR, sol, name=...) is documented; export could only read solution.npz
    (a new user's walker, session 35)."""
    d = tmp_path / "named"
    io.save_solution(d, _fake_swing_solution(), name="walk")
    assert cli.main(["export", str(d)]) == 2
    _one_line_error(capsys, "solution.npz")
    assert cli.main(["export", str(d), "--name", "walk", "--rate", "100"]) == 0
    assert (d / "commands_100Hz.csv").is_file()


def test_ctrl_c_exits_130_not_the_status_of_a_bad_input(monkeypatch, capsys):
    def interrupted(a):
        raise KeyboardInterrupt
    monkeypatch.setitem(cli.COMMANDS, "export", interrupted)
    assert cli.main(["export", "somewhere"]) == cli.INTERRUPTED == 130
    assert "interrupted" in capsys.readouterr().err


def test_a_sweep_fails_fast_where_out_cannot_be_made_or_the_scheduler_does_not_answer(
        tmp_path, capsys, monkeypatch):
    """--out that cannot be made was an internal error (exit 1); a --scheduler address that
    accepts the connection but never answers (an HTTP server, the dashboard's port) hung
    the sweep forever: both exit 2 with one line."""
    import socket
    import threading

    from stiffopt import sweep
    tasks = ROOT / "examples" / "sweep_kappa.toml"
    assert cli.main(["sweep", str(tasks), "--out", str(_blocked(tmp_path)), "--workers", "0",
                     "--quiet"]) == 2
    _one_line_error(capsys, "--out")
    pytest.importorskip("dask.distributed")
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []
    threading.Thread(target=lambda: [held.append(srv.accept()) for _ in range(4)],
                     daemon=True).start()
    monkeypatch.setattr(sweep, "CONNECT_SECONDS", 1.0)
    port = srv.getsockname()[1]
    assert cli.main(["sweep", str(tasks), "--out", str(tmp_path / "o"), "--scheduler",
                     f"tcp://127.0.0.1:{port}", "--quiet"]) == 2
    _one_line_error(capsys, "--scheduler", "cannot connect to a Dask scheduler")
    srv.close()


def test_a_key_outside_its_table_and_a_key_swept_twice_are_named():
    """'d_start = 0.4' above any table read as an unknown section; sweeping kappa and
    actuator.kappa said 'task 2 repeats task 1'."""
    from stiffopt import sweep
    with pytest.raises(config.ConfigError, match=r"d_start: a key outside any table; expected it in \[task\]"):
        config.validate({"d_start": 0.4})
    with pytest.raises(config.ConfigError, match=r"sweep.actuator.kappa: not allowed beside sweep.kappa"):
        sweep.parse_sweep({"kappa": [700.0, 800.0], "actuator": {"kappa": [900.0]}})


def test_simulate_reads_a_solution_saved_under_another_name(tmp_path, capsys):
    """export took --name; simulate could not (a new user's check, session 35)."""
    d = _solved_folder(tmp_path)
    (d / "solution.npz").rename(d / "plan.npz")
    (d / "solution.json").rename(d / "plan.json")
    assert cli.main(["simulate", str(d), "--quiet"]) == 2
    _one_line_error(capsys, "solution.npz")
    assert cli.main(["simulate", str(d), "--quiet", "--name", "plan"]) == 0
    assert (d / "simulate.json").is_file()
