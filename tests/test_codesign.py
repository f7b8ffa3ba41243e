"""Co-design (issue 17 part 3): parameter paths and log packing, the envelope gradient of
J*(theta) against central differences of re-solved optima, the bilevel optimum against a
sweep grid, no recompilation across theta, bad arguments."""
import numpy as np
import pytest

import stiffopt as so
from stiffopt import codesign as cd
from stiffopt import sweep_tasks
from stiffopt.problems import brachiation as bx
from stiffopt.temporal.options import resolve
from stiffopt.temporal.variables import OuterVariables, pack, set_param, unpack, with_floats

NAMES = ("act.kappa", "act.B")
TIGHT = bx.SOLVER_OPTIONS._replace(tol=1e-10)
INNER = so.TemporalOptions(trust_radius=0.05, tol=1e-8, inexact_tol=None)


@pytest.fixture(scope="module")
def swing60():
    return bx.swing_problem(N=60)


def _solve(prob, **theta):
    p = prob.params
    for k, v in theta.items():
        p = set_param(p, f"act.{k}", v)
    return so.solve_spatiotemporal(prob.replace(params=p), np.zeros(2), temporal=INNER,
                                   options=TIGHT, progress=False)


def test_pack_unpack_paths_and_logs(swing60):
    var = OuterVariables((0,), NAMES + ("R2",), NAMES)
    data = swing60.data()
    data = data._replace(params=with_floats(data.params, var.param_names))
    v = pack(var, data)
    np.testing.assert_allclose(v, [np.log(0.8), np.log(771.0), np.log(0.03), 0.01])
    back = unpack(var, v + np.array([0.1, 0.2, -0.1, 0.5]), data)
    assert back.params["act"].kappa == pytest.approx(771.0 * np.exp(0.2))
    assert back.params["act"].B == pytest.approx(0.03 * np.exp(-0.1))
    assert back.params["R2"] == pytest.approx(0.51)
    assert back.params["act"].C == data.params["act"].C        # the rest untouched
    assert data.params["act"].kappa == 771.0                   # no mutation


def test_log_bounds_and_bad_paths(swing60):
    t = so.TemporalOptions(free_params=NAMES, log_params=NAMES,
                           param_bounds={"act.kappa": (300.0, 3000.0)})
    _, var, _, st = resolve(swing60, t, swing60.data())
    assert var.log_names == NAMES
    np.testing.assert_allclose(np.asarray(st.lo)[1:], [np.log(300.0), -np.inf])
    np.testing.assert_allclose(np.asarray(st.hi)[1:], [np.log(3000.0), np.inf])
    for bad, word in [(dict(free_params=("act.nope",)), "act.nope"),
                      (dict(free_params=("act.B",), log_params=("act.C",)), "log_params"),
                      (dict(free_params=("act.B",), param_bounds={"act.B": (0.05, 0.1)}),
                       "param_bounds"),
                      (dict(free_params=("act.B",), log_params=("act.B",),
                            param_bounds={"act.B": (-1.0, 0.1)}), "param_bounds")]:
        with pytest.raises(ValueError, match=word.replace(".", r"\.")):
            resolve(swing60, so.TemporalOptions(**bad), swing60.data())


def test_envelope_gradient_matches_central_differences_of_resolved_optimum(swing60):
    """dJ*/dlog(kappa), dJ*/dlog(B) (durations optimized inside) against (J*(+h) - J*(-h))/2h
    of two re-solved spatio-temporal problems per parameter."""
    s = _solve(swing60)
    var = OuterVariables((), NAMES, NAMES)
    g = cd.task_gradient(swing60, var, s, swing60.x0)
    h = 1e-3
    fd = [(_solve(swing60, kappa=771 * np.exp(h)).cost
           - _solve(swing60, kappa=771 * np.exp(-h)).cost) / (2 * h),
          (_solve(swing60, B=0.03 * np.exp(h)).cost
           - _solve(swing60, B=0.03 * np.exp(-h)).cost) / (2 * h)]
    np.testing.assert_allclose(g, fd, rtol=3e-3)
    assert abs(g[1]) > 0.1 and abs(g[0]) > 0.1                  # not a trivial zero


def test_codesign_optimum_lies_in_the_sweep_grids_best_cell():
    """Sweep kappa (N = 100) and co-design it from the nominal 771 N/m: the optimum lies
    between the best grid cell's neighbours and its cost is no worse than the grid's best;
    the second run (another start) compiles nothing."""
    prob = bx.swing_problem(N=100)
    grid = np.linspace(400.0, 1400.0, 6)
    inner = so.TemporalOptions(trust_radius=0.05)
    J = [so.solve_spatiotemporal(prob.replace(params=set_param(prob.params, "act.kappa", k)),
                                 np.zeros(2), temporal=inner, options=bx.SOLVER_OPTIONS,
                                 progress=False).cost for k in grid]
    best = int(np.argmin(J))
    r = cd.solve_codesign(prob, free_params=("act.kappa",),
                          param_bounds={"act.kappa": (400.0, 1400.0)},
                          options=bx.SOLVER_OPTIONS)
    k = r.params["act.kappa"]
    assert grid[max(best - 1, 0)] <= k <= grid[min(best + 1, len(grid) - 1)]
    assert r.cost <= min(J) + 1e-9
    assert r.success and abs(r.gradient["act.kappa"]) * k < 1e-3 * r.cost
    sweep_tasks._listen()
    n0 = sweep_tasks._counts()[0]
    start = prob.replace(params=set_param(prob.params, "act.kappa", 900.0))
    r2 = cd.solve_codesign(start, free_params=("act.kappa",), max_iter=3,
                           param_bounds={"act.kappa": (400.0, 1400.0)},
                           options=bx.SOLVER_OPTIONS)
    assert sweep_tasks._counts()[0] == n0
    assert r2.evaluations >= 3


def test_weighted_tasks_sum_gradients_and_costs(swing60):
    """Two targets: F and dF are the weighted sums of the single-task values."""
    data = [swing60.data(params={**swing60.params, "target": np.array([d, 0.0, 0, 0])})
            for d in (0.44, 0.48)]
    r = cd.solve_codesign(swing60, data, [0.25, 0.75], free_params=("act.kappa",),
                          max_iter=1, temporal=INNER, options=TIGHT)
    first = r.history[0]
    var = OuterVariables((), ("act.kappa",), ("act.kappa",))
    singles = []
    for d in data:
        s = so.solve_spatiotemporal(swing60.replace(params=d.params), np.zeros(2),
                                    temporal=INNER, options=TIGHT, progress=False)
        singles.append((s.cost, cd.task_gradient(swing60, var, s, swing60.x0)[0]))
    np.testing.assert_allclose(first["costs"], [c for c, _ in singles], rtol=1e-9)
    # (rtol 1e-5: the single solves end in final_solve's full-tolerance re-solve, the
    # co-design's batched loop at its kept inner solve; with the undamped warm starts of
    # this version the two agree in J to 1e-9 and in this envelope gradient to 6e-6)
    np.testing.assert_allclose(first["gradient"][0],
                               0.25 * singles[0][1] + 0.75 * singles[1][1], rtol=1e-5)
    from stiffopt.hybrid import batch_data
    batched = batch_data(data[0], 2)
    batched.params["target"] = np.stack([d.params["target"] for d in data])
    rb = cd.solve_codesign(swing60, batched, [0.25, 0.75], free_params=("act.kappa",),
                           max_iter=1, temporal=INNER, options=TIGHT)
    np.testing.assert_allclose(rb.history[0]["costs"], first["costs"], rtol=1e-9)


def test_codesign_rejects_bad_arguments(swing60):
    for kw, word in [(dict(free_params=("robot.l2",)), "initial state"),
                     (dict(free_params=("act.u1_max",)), "control bounds"),
                     (dict(free_params=()), "free_params"),
                     (dict(free_params=("act.kappa",), weights=[-1.0]), "weights"),
                     (dict(free_params=("act.kappa",), log_params=("act.B",)), "log_params"),
                     (dict(free_params=("u2",), temporal=so.TemporalOptions(
                         free_params=("u2",))), "temporal.free_params")]:
        with pytest.raises(ValueError, match=word):
            cd.solve_codesign(swing60, **kw)
    with pytest.raises(ValueError, match="max_iter"):
        cd.solve_codesign(swing60, free_params=("act.kappa",), max_iter=-1)


def test_max_iter_zero_evaluates_the_start_design_only(swing60):
    """SciPy's maxiter = 0 still took a line-search step: a new user's gradient check at
    the start design moved the design (60 -> 79 N/m, session 35)."""
    r = cd.solve_codesign(swing60, free_params=("act.kappa",), max_iter=0, temporal=INNER,
                          options=TIGHT)
    assert r.evaluations == 1 and not r.success and "not optimized" in r.message
    assert r.params["act.kappa"] == pytest.approx(float(swing60.params["act"].kappa), rel=1e-12)
    assert np.isfinite(r.gradient["act.kappa"])


def test_codesign_stops_at_the_same_design_at_every_scale_of_the_cost(swing60):
    """F scaled by 1e-4 (the task's weight): the same design after the same evaluations.
    SciPy's ftol divides by max(|F|, 1), an absolute test below F = 1; a new user's jumper
    (F 0.0166) stopped at its start design with the slope 0.13 |F| per unit of log c and
    SciPy's success (session 36). The start design is evaluated exactly as given."""
    kw = dict(free_params=("act.kappa",), param_bounds={"act.kappa": (200.0, 3000.0)},
              max_iter=6, temporal=INNER, options=TIGHT)
    a = cd.solve_codesign(swing60, **kw)
    b = cd.solve_codesign(swing60, weights=[1e-4], **kw)
    assert b.evaluations == a.evaluations
    assert b.params["act.kappa"] == pytest.approx(a.params["act.kappa"], rel=1e-9)
    assert b.cost == pytest.approx(1e-4 * a.cost, rel=1e-9)
    assert a.history[0]["params"]["act.kappa"] == float(swing60.params["act"].kappa)


def test_a_design_where_F_still_slopes_is_not_a_success():
    z, lo, hi = np.array([0.0, 1.0, 2.0]), np.array([-1.0, 1.0, -1.0]), np.array([1.0, 3.0, 2.0])
    names = ("a", "b", "c")
    # free with a slope; on the lower bound pressing outward (held); on the upper bound
    # pressing inward (not held)
    assert cd.not_stationary(z, np.array([1e-2, 5.0, 1e-2]), lo, hi, 1e-7, names) == [
        "a dF/dz = 0.01", "c dF/dz = 0.01"]
    assert cd.not_stationary(z, np.array([1e-5, 5.0, -5.0]), lo, hi, 1e-7, names) == []
    assert cd.not_stationary(z, np.array([np.nan, 0.0, 0.0]), lo, hi, 1e-7, names) == [
        "a dF/dz = nan"]


@pytest.mark.slow
def test_bilevel_codesign_agrees_with_algorithm_1_over_parameters_and_duration():
    """Two independent outer methods on one task (kappa, B, T free, N = 100): L-BFGS-B over
    re-solved J*(kappa, B) and Algorithm 1's trust-region loop with kappa, B as free
    parameters (exact Hessian) reach one optimum."""
    prob = bx.swing_problem(N=100)
    bounds = {"act.kappa": (200.0, 3000.0), "act.B": (0.01, 0.06)}
    r = cd.solve_codesign(prob, free_params=NAMES, param_bounds=bounds,
                          options=bx.SOLVER_OPTIONS, max_iter=60)
    joint = so.solve_spatiotemporal(prob, np.zeros(2), options=bx.SOLVER_OPTIONS, progress=False,
                                    temporal=so.TemporalOptions(
                                        trust_radius=0.05, max_outer=80, free_params=NAMES,
                                        log_params=NAMES, param_bounds=bounds))
    assert joint.cost == pytest.approx(r.cost, rel=1e-4)
    assert joint.params["act"].kappa == pytest.approx(r.params["act.kappa"], rel=5e-3)
    assert joint.params["act"].B == pytest.approx(r.params["act.B"], rel=5e-3)
    assert joint.durations[0] == pytest.approx(r.durations[0, 0], rel=1e-3)


@pytest.mark.slow
def test_exact_hessian_in_log_kappa_matches_differences_of_resolved_gradients(swing60):
    """Algorithm 1's exact Hessian of J*(log T, log kappa) (augmented model through the
    nested, log-packed parameter): its Schur complement H_kk - H_kT^2 / H_TT, the curvature
    of J* with T re-optimized, equals central differences of the envelope gradient of
    re-solved problems; the adjoint gradient equals reverse mode."""
    import types

    from stiffopt.temporal import sensitivities as sens
    var = OuterVariables((0,), ("act.kappa",), ("act.kappa",))

    def derivatives(s):
        data = swing60.data(durations=s.durations, params=s.params)
        data = data._replace(params=with_floats(data.params, var.param_names))
        v = pack(var, data)
        st = types.SimpleNamespace(xs=tuple(s.x), us=tuple(s.u))
        g, H, _ = sens.optimal_cost_derivatives(swing60, var, v, data, st, mu=0.0)
        return np.asarray(g), np.asarray(H), np.asarray(
            sens.outer_gradient(swing60, var, v, data, tuple(s.u)))

    g, H, g_rev = derivatives(_solve(swing60))
    np.testing.assert_allclose(g, g_rev, rtol=1e-9, atol=1e-10)
    h = 2e-3
    gp = derivatives(_solve(swing60, kappa=771 * np.exp(h)))[2]
    gm = derivatives(_solve(swing60, kappa=771 * np.exp(-h)))[2]
    fd = (gp[1] - gm[1]) / (2 * h)
    assert H[1, 1] - H[0, 1] ** 2 / H[0, 0] == pytest.approx(fd, rel=1e-2)
    assert abs(H[0, 1]) > 1.0               # the coupling is not negligible (36.7 measured)
