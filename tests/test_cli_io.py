"""Command line, configuration validation, saving/loading, export."""
import json

import numpy as np
import pytest

import stiffopt as so
from stiffopt import cli
from stiffopt.config import ConfigError, validate
from stiffopt.errors import InputError
from stiffopt.export import resample
from stiffopt.io import load, save_solution
from stiffopt.simulate import replay
from test_temporal import one_phase

BAD_FLAGS = [
    ["solve", "brachiation", "--d-start", "-0.4", "--out", "o"],
    ["solve", "brachiation", "--d-start", "0", "--out", "o"],
    ["solve", "brachiation", "--d-start", "nan", "--out", "o"],
    ["solve", "brachiation", "--d-start", "inf", "--out", "o"],
    ["solve", "brachiation", "--d-start", "0.95", "--out", "o"],
    ["solve", "brachiation", "--d-target", "-1", "--out", "o"],
    ["solve", "brachiation", "--d-target", "2.0", "--out", "o"],
    ["solve", "brachiation", "--T", "0", "--out", "o"],
    ["solve", "brachiation", "--T", "-0.5", "--out", "o"],
    ["solve", "brachiation", "--T", "nan", "--out", "o"],
    ["solve", "brachiation", "--N", "0", "--out", "o"],
    ["solve", "brachiation", "--N", "-5", "--out", "o"],
    ["solve", "--out", "o"],
    ["export", "/nonexistent/dir"],
    ["simulate", "/nonexistent/dir"],
]

BAD_TOML = [
    ("[task]\nd_start = 0.42\nbogus = 1\n", "task.bogus"),
    ("[tasks]\nd_start = 0.42\n", "tasks"),
    ("[task]\nd_start = 'far'\n", "task.d_start"),
    ("[task]\nN = 10.5\n", "task.N"),
    ("[task]\nN = 0\n", "task.N"),
    ("[task]\nintegrator = 'leapfrog'\n", "task.integrator"),
    ("[task]\nfixed_stiffness = 1\n", "task.fixed_stiffness"),
    ("[task]\nu2 = 2.0\n", "task.u2"),
    ("[task]\nT = inf\n", "task.T"),
    ("[task]\nT = nan\n", "task.T"),
    ("[robot]\nm1 = -1.0\n", "robot.m1"),
    ("[robot]\nm2 = 0.0\n", "robot.m2"),
    ("[robot]\nI1 = -0.1\n", "robot.I1"),
    ("[robot]\nl1 = 0.0\n", "robot.l1"),
    ("[robot]\nlc1 = 0.9\n", "robot.lc1"),
    ("[robot]\nd2 = -0.01\n", "robot.d2"),
    ("[robot]\ng = 0.0\n", "robot.g"),
    ("[actuator]\nkappa = -771.0\n", "actuator.kappa"),
    ("[actuator]\nB = 0.2\nC = 0.1\n", "actuator.C"),
    ("[actuator]\nalpha1 = 0.0\n", "actuator.alpha1"),
    ("[cost]\nQT = [1.0, 2.0]\n", "cost.QT"),
    ("[cost]\nQT = [1.0, 2.0, -3.0, 4.0]\n", "cost.QT[2]"),
    ("[cost]\nR1 = [0.0, 1e-4]\n", "cost.R1[0]"),
    ("[cost]\nR2 = -0.01\n", "cost.R2"),
    ("[temporal]\nmethod = 'adam'\n", "temporal.method"),
    ("[temporal]\nmax_outer = 0\n", "temporal.max_outer"),
    ("[temporal]\ntrust_radius = -1.0\n", "temporal.trust_radius"),
    ("[solver]\nmax_iter = true\n", "solver.max_iter"),
    ("[task\nd_start = 0.4\n", "not valid TOML"),
    ("task = 3\n", "task"),
    ("[task]\nd_start = 0.42\nd_start = 0.43\n", "not valid TOML"),
]


@pytest.mark.parametrize("argv", BAD_FLAGS)
def test_bad_flags_exit_2_with_one_line(argv, capsys, tmp_path):
    argv = [a if a != "o" else str(tmp_path / "o") for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("stiffopt: error:")
    assert "Traceback" not in err[0]


@pytest.mark.parametrize("text, key", BAD_TOML)
def test_bad_toml_exit_2_naming_the_key(text, key, capsys, tmp_path):
    f = tmp_path / "task.toml"
    f.write_text(text)
    assert cli.main(["solve", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err


def test_a_bar_too_close_for_the_links_is_refused_by_the_validation():
    """It passed the validation and the build then raised an unnamed error (exit 1)."""
    with pytest.raises(ConfigError, match=r"task.d_start.*\|l1 - l2\|"):
        validate({"robot": {"l2": 0.2, "lc2": 0.1}, "task": {"d_start": 0.2}})


def test_valid_config_normalizes():
    cfg = validate({"task": {"d_start": 0.42, "N": 100}, "cost": {"R2": 0}})
    assert cfg["task"]["N"] == 100 and cfg["cost"]["R2"] == 0.0
    with pytest.raises(ConfigError):
        validate({"task": {"d_start": float("nan")}})


def test_save_load_roundtrip_and_replay_is_identical(tmp_path):
    prob = one_phase(N=20)
    sol = so.solve(prob, options=so.ILQROptions(max_iter=3))
    save_solution(tmp_path, sol)
    back = load(tmp_path)
    for a, b in zip(sol.x + sol.u + sol.gains + sol.t, back.x + back.u + back.gains + back.t):
        np.testing.assert_array_equal(a, b)
    assert back.cost == sol.cost and back.status == sol.status
    r1 = replay(prob, sol, feedback=True)
    r2 = replay(prob, back, feedback=True)
    np.testing.assert_array_equal(r1.x[0], r2.x[0])
    meta = json.loads((tmp_path / "solution.json").read_text())
    assert "versions" in meta and meta["status"] == sol.status.name
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporaries
    with pytest.raises(InputError, match="missing"):
        load(tmp_path / "missing")
    with pytest.raises(ValueError, match="sol: expected a stiffopt.Solution"):
        save_solution(sol, tmp_path)           # swapped: pathlib's TypeError before


def test_a_failed_solve_loads_with_its_message_and_non_finite_numbers(tmp_path):
    """A saved solve's own message comes back (not the status's generic text), and the
    non-finite numbers JSON stores as strings come back as floats: the loaded solution
    prints as the saved one did."""
    sol = so.solve(one_phase(N=20), options=so.ILQROptions(max_iter=3))
    sol.message = "the rollout of iteration 2 is not finite (a test's own words)"
    sol.cost_terms = {**sol.cost_terms, "terminal": float("inf"),
                      "running": [float("nan")] * len(sol.cost_terms["running"])}
    sol.info = {**sol.info, "gradient": [float("nan"), float("-inf")]}
    save_solution(tmp_path, sol)
    back = load(tmp_path)
    assert back.message == sol.message
    assert back.cost_terms["terminal"] == float("inf")
    assert all(np.isnan(v) for v in back.cost_terms["running"])
    assert np.isnan(back.info["gradient"][0]) and back.info["gradient"][1] == -np.inf
    assert str(back) == str(sol)


def test_export_resamples_zero_order_hold(tmp_path):
    prob = one_phase(N=20, T=2.0)
    sol = so.solve(prob, options=so.ILQROptions(max_iter=3))
    save_solution(tmp_path, sol)
    assert cli.main(["export", str(tmp_path), "--rate", "100", "--gains"]) == 0
    csv = tmp_path / "commands_100Hz.csv"
    lines = csv.read_text().splitlines()
    assert "solve status MAX_ITERATIONS" in lines[0] or "solve status CONVERGED" in lines[0]
    assert lines[1].startswith("# t [s],phase [-],u1 [-]")    # no task.toml: units not known
    arr = np.loadtxt(csv, delimiter=",")
    assert arr.shape[0] == 201 and arr.shape[1] == 2 + 1 + 2
    t, _, u, _ = resample(sol, 100.0)
    k = np.minimum((t / 0.1 + 1e-9).astype(int), 19)
    np.testing.assert_allclose(u[:, 0], sol.u[0][k, 0])
    np.testing.assert_allclose(arr[:, 2], u[:, 0], rtol=1e-8)


def test_export_refuses_a_non_finite_solution_and_a_bad_rate(tmp_path):
    from stiffopt.export import export_csv, resample
    sol = so.solve(one_phase(N=20), options=so.ILQROptions(max_iter=3))
    for rate in (0.0, -10.0, float("nan")):
        with pytest.raises(ValueError, match="rate"):
            resample(sol, rate)
    sol.status = so.Status.NON_FINITE
    with pytest.raises(ValueError, match="NON_FINITE"):
        export_csv(sol, tmp_path / "c.csv", 100.0)
    save_solution(tmp_path, sol)
    assert cli.main(["export", str(tmp_path), "--rate", "100"]) == 2
    assert not (tmp_path / "commands_100Hz.csv").exists()


def test_help_of_every_subcommand(capsys):
    for sub in ["reproduce", "solve", "export", "simulate", "bench"]:
        with pytest.raises(SystemExit) as e:
            cli.main([sub, "--help"])
        assert e.value.code == 0
        assert "usage: stiffopt " + sub in capsys.readouterr().out


@pytest.mark.parametrize("per_iteration", [True, False])
def test_ctrl_c_returns_best_iterate_with_status(monkeypatch, per_iteration):
    """Ctrl-C while the second compiled call is dispatched: the solve returns the state of
    the first, ``INTERRUPTED``. With a callback that reads the state each call is one
    iteration; without, one chunk of up to ``CHUNK`` iterations (here 4 of them)."""
    from stiffopt import driver, solver
    from test_regularization import _swing_up
    prob = _swing_up(20)        # 17 iterations
    calls = {"n": 0}
    real = solver.jit_chunk

    def chunk(problem, row, data, s, opts, limit):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(problem, row, data, s, opts, np.minimum(limit, 4))
    monkeypatch.setattr(solver, "jit_chunk", chunk)
    cbs = (driver.EachStep(lambda s: None),) if per_iteration else ()
    sol = so.solve(prob, np.zeros(1), callbacks=cbs)
    assert sol.status == so.Status.INTERRUPTED and "interrupted" in sol.message
    assert sol.iterations == (1 if per_iteration else 4) and np.isfinite(sol.cost)
    assert len(sol.history) == sol.iterations + 1
    assert sol.cost <= sol.history[0]["cost"]


def test_chunked_drive_computes_the_same_states_rows_and_final_gains():
    """Several iterations per compiled call (drive's ``chunk``, :func:`chunk_loop`) change
    how often Python sees the solve, not what it computes: the rows, the final state and
    the final gains' step of the one-iteration-per-call drive; a callback that reads the
    state gets each iteration's own (one iteration per call)."""
    import jax
    from stiffopt import driver, ilqr, solver
    from test_regularization import _swing_up
    prob = _swing_up(20)        # 17 iterations
    data, opts = prob.data(), solver.traced_options(so.ILQROptions())
    us = solver.initial_controls(prob, np.zeros(1))
    chunk = jax.jit(lambda d, s, k: driver.chunk_loop(
        lambda z: ilqr.ilqr_step(prob, d, z, opts), solver._ROW.traced, 3, k, s))
    init = lambda u: ilqr.jit_init(prob, data, u, opts)  # noqa: E731
    hist = driver.History()
    plain = driver.drive(init, lambda s: ilqr.jit_step(prob, data, s, opts), us, [hist],
                         solver._ROW, lookahead=True)
    runs = {}
    for reads in (False, True):
        h, seen = driver.History(), []
        cbs = [h] + ([driver.EachStep(lambda s: seen.append(int(s.iteration)))] if reads else [])
        runs[reads] = driver.drive(init, lambda s, k: chunk(data, s, k), us, cbs, solver._ROW,
                                   lookahead=True, chunk=3) + (list(h), seen)
    assert len(hist) >= 6     # more than one chunk
    for s, status, ahead, h, seen in runs.values():
        assert status == plain[1] == so.Status.CONVERGED and len(h) == len(hist)
        for a, b in zip(h, hist):
            assert a.keys() == b.keys()
            np.testing.assert_allclose([a[k] for k in a], [b[k] for k in b], rtol=1e-12)
        for x, y in zip(jax.tree_util.tree_leaves((s, ahead)),
                        jax.tree_util.tree_leaves(plain[::2])):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-10, atol=1e-12)
    assert runs[True][4] == list(range(1, len(hist)))


def test_lookahead_computes_the_same_states_and_the_final_gains_step():
    """drive's lookahead (each step dispatched before its state's row is fetched) changes
    when the steps run, not what they compute: the same rows and states, bit for bit, and
    ``ahead`` is the step of the last state (the final gains of the fixed-time solve)."""
    import jax
    from stiffopt import driver, ilqr, solver
    prob = one_phase(N=30)
    data, opts = prob.data(), solver.traced_options(so.ILQROptions())
    us = solver.initial_controls(prob, None)
    runs = {}
    for look in (False, True):
        hist = driver.History()
        runs[look] = driver.drive(lambda u: ilqr.jit_init(prob, data, u, opts),
                                  lambda s: ilqr.jit_step(prob, data, s, opts), us, [hist],
                                  solver._ROW, lookahead=look) + (list(hist),)
    (s0, st0, a0, h0), (s1, st1, a1, h1) = runs[False], runs[True]
    assert st0 == st1 == so.Status.CONVERGED and a0 is None and h0 == h1 and len(h0) >= 3
    for x, y in zip(jax.tree_util.tree_leaves(s0), jax.tree_util.tree_leaves(s1)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    gains = ilqr.jit_step(prob, data, s1, opts)
    for x, y in zip(jax.tree_util.tree_leaves(a1), jax.tree_util.tree_leaves(gains)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_packed_summary_row_is_the_plain_row():
    """One transfer per row: the same keys in the same order, values and Python types as
    the row fetched field by field (integers stay integers, vectors lists)."""
    import jax.numpy as jnp
    from stiffopt import driver, ilqr, solver
    prob = one_phase(N=30)
    data, opts = prob.data(), solver.traced_options(so.ILQROptions())
    state = ilqr.jit_step(prob, data, ilqr.jit_init(prob, data, solver.initial_controls(
        prob, None), opts), opts)

    def summary(s):
        return {"iteration": s.iteration, "cost": s.cost, "u0": s.us[0][0],
                "flag": s.mu > 0, "mu": s.mu}
    plain = driver._host_row(summary, state)
    packed = driver.PackedSummary(summary).host(state)
    assert packed == plain and list(packed[0]) == list(summary(state))
    assert isinstance(packed[0]["iteration"], int) and isinstance(packed[0]["u0"], list)
    assert isinstance(packed[0]["flag"], bool) and packed[1] == int(jnp.asarray(state.status))


def test_bound_packed_summary_is_the_plain_row_and_compiles_once_for_every_solve():
    """A summary of the state and one solve's arguments (``PackedSummary(...,
    with_args=True).bind(static, dynamic)``), as the temporal solve's history row: the row
    of plain Python values of the eager summary, in its key order; other numbers in the
    dynamic argument (another solve of the same sizes) lower nothing new."""
    import jax
    import jax.numpy as jnp
    from stiffopt import driver, ilqr, solver
    prob = one_phase(N=30)
    data, opts = prob.data(), solver.traced_options(so.ILQROptions())
    state = ilqr.jit_step(prob, data, ilqr.jit_init(prob, data, solver.initial_controls(
        prob, None), opts), opts)

    def summary(s, scale, d):
        return {"cost": s.cost * scale, "durations": jnp.exp(jnp.log(d.durations)),
                "iteration": s.iteration}
    packed = driver.PackedSummary(summary, with_args=True)
    row, code = packed.bind(2.0, data).host(state)
    plain = driver._host_row(lambda s: summary(s, 2.0, data), state)
    assert (row, code) == plain and list(row) == ["cost", "durations", "iteration"]
    assert row["cost"] == 2.0 * float(state.cost) and isinstance(row["iteration"], int)
    lowered = []
    jax.monitoring.register_event_listener(
        lambda name, *a, **k: lowered.append(name) if "jaxpr_to_mlir" in name else None)
    other = prob.data(durations=[1.7])
    row2, _ = packed.bind(2.0, other).host(state)
    assert row2["durations"] == pytest.approx([1.7]) and not lowered, lowered


def test_policy_index_is_robust_to_round_off():
    prob = one_phase(N=20, T=2.0)
    sol = so.solve(prob, options=so.ILQROptions(max_iter=2))
    dt = 0.1
    t = 0.0
    for k in range(20):  # accumulated times land on grid points up to round-off
        np.testing.assert_array_equal(sol.policy(0, t, sol.x[0][k]), sol.u[0][k])
        t += dt


def test_an_interrupted_solve_stays_interrupted_when_its_gains_are_indefinite():
    """Callers act on INTERRUPTED (Ctrl-C, the MPC's time budget): indefinite final gains
    are then said in info and the message, not put in its place."""
    from stiffopt.solver import interrupted_stays
    info = {}
    assert interrupted_stays(so.Status.INTERRUPTED, so.Status.INDEFINITE_GAINS, info) \
        == so.Status.INTERRUPTED and info == {"indefinite_gains": True}
    for stopped in (so.Status.CONVERGED, so.Status.MAX_ITERATIONS):
        # the reason the loop stopped is kept beside the flag (it was erased: session 35)
        info = {}
        assert interrupted_stays(stopped, so.Status.INDEFINITE_GAINS, info) \
            == so.Status.INDEFINITE_GAINS and info == {"stopped_as": stopped.name}
    info = {}
    assert interrupted_stays(so.Status.MAX_ITERATIONS, so.Status.MAX_ITERATIONS, info) \
        == so.Status.MAX_ITERATIONS and info == {}


def test_a_nonfinite_initial_state_is_shown_as_it_is_not_as_zeros():
    from stiffopt.solver import _checked
    xs = (np.array([[np.nan, 0.0], [np.nan, np.nan]]),)
    status, message, held = _checked(so.Status.NON_FINITE, xs, (np.zeros((1, 1)),), ())
    assert np.isnan(held[0]).all() == np.isnan(xs[0]).all() and np.isnan(held[0][0, 0])
    assert "no finite state to hold" in message
    xs = (np.array([[1.0, 2.0], [np.nan, 0.0]]),)
    _, message, held = _checked(so.Status.NON_FINITE, xs, (np.zeros((1, 1)),), ())
    np.testing.assert_array_equal(held[0][1], [1.0, 2.0])
    assert "held at the last finite state" in message


def test_drive_refuses_a_plain_function_as_a_callback():
    from stiffopt import driver
    with pytest.raises(TypeError, match="EachStep"):
        driver.drive(lambda s: s, lambda s: s, None, [print])


def test_solver_options_that_would_change_the_iteration_silently_are_rejected():
    prob = one_phase(N=10)
    for bad, name in (({"max_iter": 0}, "max_iter"), ({"tol": float("nan")}, "tol"),
                      ({"reg_state": -1.0}, "reg_state"),
                      ({"reg_control": 0.0}, "reg_control / reg_state"),
                      ({"stall_iter": 0}, "stall_iter"), ({"stall_tol": -1e-3}, "stall_tol"),
                      ({"early_below": float("nan")}, "early_below"),
                      ({"mu_min": 1e11}, "mu_min"), ({"min_alpha": 2.0}, "min_alpha")):
        with pytest.raises(ValueError, match=f"options.{name}"):
            so.solve(prob, options=so.ILQROptions(**bad))
    assert so.solve(prob, options=so.ILQROptions(reg_control=0.0, reg_state=1.0)).status \
        == so.Status.CONVERGED


def test_a_warning_before_the_process_runs_out_of_memory_mappings(monkeypatch):
    """At the kernel's limit of memory mappings (vm.max_map_count) LLVM aborts the process
    mid-compilation; a compilation past MAP_WARN of it warns once, with the fix."""
    import jax
    import jax.numpy as jnp
    from stiffopt import checks
    monkeypatch.setitem(checks._WATCH, "warned", False)
    monkeypatch.setattr(checks, "memory_maps", lambda: (90, 100))
    with pytest.warns(RuntimeWarning, match="max_map_count"):
        jax.jit(lambda x: x * 3.0 + 0.125)(jnp.arange(7.0)).block_until_ready()
    assert checks._WATCH["warned"] and checks._WATCH["installed"]
    monkeypatch.setattr(checks, "memory_maps", lambda: (10, 100))
    monkeypatch.setitem(checks._WATCH, "warned", False)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jax.jit(lambda x: x * 5.0 - 0.25)(jnp.arange(9.0)).block_until_ready()
    counted = checks.memory_maps()
    assert counted is None or 0 < counted[0] < counted[1]
