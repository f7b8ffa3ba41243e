"""Calibration (stiffopt.calibrate): weights recovered from the figures of full solves.

Known-answer problem: x' = u (explicit Euler, exact for any N), x(0) = 0, cost
w_u int u^2 dt + w_f (x(T) - 1)^2 + w_T T with T free. Then the optimal control is constant,
J*(T) = w_u w_f / (w_u + w_f T) + w_T T, and at the optimal duration

    T* = sqrt(w_u / w_T) - w_u / w_f,   J* = 2 sqrt(w_u w_T) - w_T w_u / w_f,
    |x(T*) - 1| = sqrt(w_u w_T) / w_f.
"""
import jax.numpy as jnp
import numpy as np
import pytest

import stiffopt as so
from stiffopt.calibrate import Evaluation, calibrate, cost_parameter_gradient

TRUE = {"w_u": 1.0, "w_T": 0.25, "w_f": 10.0}


def f(x, u, p):
    return u


def effort(x, u, p):
    return p["w_u"] * u @ u


def miss(x, p):
    return p["w_f"] * (x[0] - 1.0) ** 2


def time_cost(d, p):
    return p["w_T"] * jnp.sum(d)


def problem():
    return so.HybridProblem([so.Phase(f, effort, 4, 1.5)], [], miss, 1, 1, x0=np.zeros(1),
                            params={k: jnp.asarray(v) for k, v in TRUE.items()},
                            duration_cost=time_cost)


def analytic(w):
    T = np.sqrt(w["w_u"] / w["w_T"]) - w["w_u"] / w["w_f"]
    return {"T": T, "J": 2 * np.sqrt(w["w_u"] * w["w_T"]) - w["w_T"] * w["w_u"] / w["w_f"],
            "error": np.sqrt(w["w_u"] * w["w_T"]) / w["w_f"]}


TEMPORAL = so.TemporalOptions(tol=1e-9, max_outer=100, duration_bounds=(0.2, 6.0))


def family(w, envelope=True):
    prob = problem()
    params = {k: jnp.asarray(float(v)) for k, v in {**TRUE, **w}.items()}
    sol = so.solve_spatiotemporal(prob, temporal=TEMPORAL, params=params)
    figs = {"T": sol.final_time, "J": sol.cost, "error": abs(float(sol.x[0][-1][0]) - 1.0)}
    grads = {}
    if envelope:
        g = cost_parameter_gradient(prob, sol, params)
        grads = {"J": {k: float(g[k]) for k in w}}
    return Evaluation(figs, grads, {k: sol.status.name for k in figs})


def test_figures_and_envelope_gradient_match_the_analytic_optimum():
    ev = family(TRUE)
    a = analytic(TRUE)
    for k in a:
        assert ev.figures[k] == pytest.approx(a[k], rel=1e-6)
    assert set(ev.statuses.values()) == {"CONVERGED"}
    w_u, w_T, w_f = TRUE["w_u"], TRUE["w_T"], TRUE["w_f"]
    exact = {"w_u": np.sqrt(w_T / w_u) - w_T / w_f, "w_T": np.sqrt(w_u / w_T) - w_u / w_f,
             "w_f": w_T * w_u / w_f ** 2}
    for k, v in exact.items():
        assert ev.gradients["J"][k] == pytest.approx(v, rel=1e-5)


def test_recovers_known_weights_from_their_figures(tmp_path):
    a = analytic(TRUE)
    targets = {"T": (a["T"], 0.01), "J": (a["J"], 0.01), "error": (a["error"], 0.001)}
    free = {"w_u": (0.1, 10.0, 2.0), "w_T": (0.01, 5.0, 0.1), "w_f": (1.0, 100.0, 30.0)}
    cache = tmp_path / "cache.json"
    res = calibrate(family, free, targets, max_nfev=30, cache=cache, xtol=1e-10, ftol=1e-12)
    for k, v in TRUE.items():
        assert res.weights[k] == pytest.approx(v, rel=1e-3)
    assert res.cost < 1e-6 < res.start_cost
    assert res.jacobian_method == {"T": "finite differences", "J": "envelope",
                                   "error": "finite differences"}
    assert len(res.singular_values) == 3 and res.singular_values[-1] > 0
    assert all(np.isfinite(v) for v in res.log_std.values())
    assert max(res.null_share.values()) < 1e-12
    # a rerun continues from the cache: no new solve
    again = calibrate(family, free, targets, max_nfev=30, cache=cache, xtol=1e-10, ftol=1e-12)
    assert again.solves == 0 and again.weights == pytest.approx(res.weights)


def test_singular_values_expose_a_common_scale_the_figures_cannot_see():
    """T* and the error are invariant under scaling every weight by the same factor, so
    with only those two figures the direction (1, 1, 1)/sqrt(3) in log-weights is free."""
    a = analytic(TRUE)
    targets = {"T": (a["T"], 0.01), "error": (a["error"], 0.001)}
    free = {k: (v / 3, v * 3, v) for k, v in TRUE.items()}
    res = calibrate(lambda w: family(w, envelope=False), free, targets, max_nfev=2,
                    diff_step=1e-4)
    assert res.cost < 1e-8
    null = res.directions[-1]
    assert np.abs(null) == pytest.approx(np.full(3, 1 / np.sqrt(3)), abs=1e-3)
    assert res.singular_values.shape == (2,) and res.singular_values.min() > 1.0
    assert list(res.null_share.values()) == pytest.approx([1 / np.sqrt(3)] * 3, abs=1e-3)


@pytest.mark.parametrize("free, targets, match", [
    ({}, {"J": (1.0, 1.0)}, "free"),
    ({"w_u": (1.0, 0.5, 1.0)}, {"J": (1.0, 1.0)}, "free\\['w_u'\\]"),
    ({"w_u": (0.1, 10.0, 1.0)}, {"J": (1.0, 0.0)}, "targets\\['J'\\]"),
])
def test_bad_input_raises_before_any_solve(free, targets, match):
    def never(w):
        raise AssertionError("solved")
    with pytest.raises(ValueError, match=match):
        calibrate(never, free, targets)
    for step in (0.0, float("nan")):
        with pytest.raises(ValueError, match="diff_step"):
            calibrate(never, {"w_u": (0.1, 10.0, 1.0)}, {"J": (1.0, 1.0)}, diff_step=step)


def test_a_box_narrower_than_the_step_gives_the_true_slope_and_a_nan_figure_resumes(tmp_path):
    """Figure F(w) = w^2 with w in [1, 1.01], narrower than the 0.05 step in log w: the
    difference stays in the box (a clipped step divided by the full one gave 0.40 for
    the slope 2 w^2 = 2.0 in log w), and no recorded weight leaves the box. A family that
    returns NaN once is cached as NaN and the cache reads back (it raised on resume)."""
    seen = []

    def square(w):
        seen.append(w["w"])
        return {"F": w["w"] ** 2}
    free, targets = {"w": (1.0, 1.01, 1.0)}, {"F": (1.2, 1.0)}
    res = calibrate(square, free, targets, max_nfev=2, cache=tmp_path / "c.json")
    w = res.weights["w"]
    assert res.singular_values[0] == pytest.approx(2.0 * w * w, rel=0.02)
    assert all(1.0 <= h["weights"]["w"] <= 1.01 + 1e-12 for h in res.history)
    assert min(seen) >= 1.0 and max(seen) <= 1.01 + 1e-12
    again = calibrate(square, free, targets, max_nfev=2, cache=tmp_path / "c.json")
    assert again.solves == 0

    def nan_once(w, box={"n": 0}):
        box["n"] += 1
        return {"F": float("nan") if box["n"] == 2 else w["w"] ** 2}
    calibrate(nan_once, {"w": (0.5, 2.0, 1.0)}, targets, max_nfev=2, cache=tmp_path / "n.json")
    calibrate(nan_once, {"w": (0.5, 2.0, 1.0)}, targets, max_nfev=2, cache=tmp_path / "n.json")


@pytest.mark.slow
def test_reproduce_calibrate_quick_writes_the_interface_keys(tmp_path):
    """``stiffopt reproduce calibrate --quick`` (minutes): results.json has the issue's keys."""
    import json

    from stiffopt.cli import main
    assert main(["reproduce", "calibrate", "--out", str(tmp_path), "--quick", "--quiet"]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    for k in ("weights", "T1", "T_f", "J", "T1_ind", "T_stance_ind", "J_ind", "cycles_complete",
              "cycles_individual"):
        assert k in res["hopping"]
    for k in ("weights", "J_sequential", "J_multiphase", "final_error_sequential_m",
              "final_error_multiphase_m", "T_switch", "T_f", "J_temporal"):
        assert k in res["multiswing"]
    assert len(res["multiswing"]["T_switch"]) == 2


def test_new_weights_never_recompile():
    """Weights are traced numbers: a second family member reuses every compiled function."""
    from stiffopt import calibrate as cal
    from stiffopt import temporal
    jits = (temporal.inner.inner_solve, temporal.loop.accept,
            temporal.sensitivities.jit_outer_derivatives, cal._jit_param_gradient)
    family(TRUE)
    n = [f._cache_size() for f in jits]
    ev = family({"w_u": 2.0, "w_T": 0.5, "w_f": 20.0})
    assert [f._cache_size() for f in jits] == n
    assert ev.figures["T"] == pytest.approx(analytic({"w_u": 2.0, "w_T": 0.5, "w_f": 20.0})["T"],
                                            rel=1e-6)


def test_a_figure_that_is_not_finite_at_the_fit_is_named_not_read_as_zeros():
    """A NaN figure at the fit had its Jacobian row set to 0: the weight looked determined
    by it (rank, null_share, log_std) and the message said only `gtol` (session 35's
    review). The row is kept NaN, left out of the analysis and named in the message."""
    def family(w):
        a = w["a"]
        return {"f1": a, "f2": a ** 2 if a < 1.5 else float("nan")}    # f2 fails past 1.5
    r = calibrate(family, {"a": (0.5, 4.0, 2.0)}, {"f1": (2.0, 1.0), "f2": (4.0, 1.0)},
                  max_nfev=5)
    assert np.isnan(r.residuals["f2"]) and np.isnan(r.cost)
    assert np.all(np.isnan(r.jacobian[1])) and "not finite at the fit: f2" in r.message
    # the analysis is f1's alone: d f1 / d log(a) = a (a forward difference of diff_step),
    # so log_std = 1 / that row's entry
    assert r.jacobian[0, 0] == pytest.approx(r.weights["a"], rel=0.05)
    assert r.log_std["a"] == pytest.approx(1.0 / r.jacobian[0, 0], rel=1e-9)
    assert r.null_share["a"] == pytest.approx(0.0, abs=1e-12)
