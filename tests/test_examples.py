"""The tutorials' scripts under examples/, in their --quick versions (the docs cannot rot).

Each test runs a script's ``main`` in this process and checks what its tutorial page
claims: the pendulum ends upright at a stationary final time, the hop's optimal phase
durations are the closed-form ones, the validation finds the feedback law robust where the
open-loop commands are not, MPC absorbs a push that the time-indexed law cannot, and a sweep
gives the same rows in this process and on two Dask workers, its best cell agreeing with
the co-design optimum.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="module", autouse=True)
def _examples_on_path():
    sys.path.insert(0, str(EXAMPLES))
    yield
    sys.path.remove(str(EXAMPLES))


def _png(path: Path):
    assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pendulum_swingup_ends_upright_at_a_stationary_final_time(tmp_path):
    import pendulum_swingup as ex
    r = ex.main(["--quick", "--out", str(tmp_path)])
    assert r["status"] == "CONVERGED"
    assert r["theta_T"] == pytest.approx(np.pi, abs=1e-2)
    assert abs(r["omega_T"]) < 1e-2
    # the solver's gradient dJ/dlog T ~ 0 ...
    assert abs(r["dJ_dlogT"]) < 1e-3 * r["J"]
    # ... and, independently, fixed-time optima on either side of T* cost more
    assert r["J_at_0.97T"] > r["J"] and r["J_at_1.03T"] > r["J"]
    _png(tmp_path / "pendulum_swingup.png")


def test_hopping_point_mass_durations_match_the_closed_form(tmp_path):
    import hopping_point_mass as ex
    r = ex.main(["--quick", "--out", str(tmp_path)])
    assert r["status"] == "CONVERGED"
    np.testing.assert_allclose(r["durations"], r["analytic_durations"], rtol=2e-3)
    assert r["J"] == pytest.approx(r["J_analytic"], rel=2e-3)
    assert r["apex_height"] == pytest.approx(ex.PARAMS["H1"], abs=1e-3)
    _png(tmp_path / "hopping_point_mass.png")


def test_closed_form_is_the_minimum_of_the_stance_cost():
    """The analytic stance duration minimizes the stance cost formula (independent of the
    solver: a check of the tutorial's algebra)."""
    import hopping_point_mass as ex
    p = ex.PARAMS
    g = p["g"]
    a, b = p["e"] * np.sqrt(2 * g * ex.H0), np.sqrt(2 * g * p["H1"])
    taus = np.linspace(0.3, 1.0, 7001)
    cost = p["r"] * p["m"] ** 2 * (4 * (a * a - a * b + b * b) / taus + 2 * g * (a + b)
                                   + g * g * taus)
    d, J = ex.analytic()
    assert taus[np.argmin(cost)] == pytest.approx(d[1], abs=2e-4)
    assert cost.min() == pytest.approx(J, rel=1e-6)


def test_validation_feedback_is_robust_open_loop_is_not(tmp_path):
    import validate_hop as ex
    r = ex.main(["--quick", "--out", str(tmp_path)])
    H1 = 0.6
    for k in ("planned_apex", "replay_apex_open_loop", "replay_apex_feedback", "event_apex"):
        assert r[k] == pytest.approx(H1, abs=2e-3), k
    np.testing.assert_allclose(r["event_times"], r["planned_times"], atol=5e-3)
    assert abs(r["mismatched_event_apex_feedback"] - H1) < ex.TOL
    assert abs(r["mismatched_event_apex_open_loop"] - H1) > ex.TOL
    rates = r["success_rates"]
    assert rates["feedback, time-based"] == 1.0
    assert rates["feedback, state-triggered"] == 1.0
    assert rates["open loop, time-based"] < 0.5
    _png(tmp_path / "validate_hop.png")


def test_mpc_absorbs_a_push_the_time_indexed_feedback_cannot(tmp_path):
    import mpc_push as ex
    r = ex.main(["--quick", "--out", str(tmp_path)])
    assert r["status"] == "CONVERGED"
    assert r["final_error_nominal"] < ex.TOL          # without the push the law arrives
    assert r["final_error_feedback"] > ex.TOL         # after it, it runs out of time
    assert r["final_error_mpc"] < ex.TOL              # re-planned: it arrives, later
    assert r["T_mpc"] > r["T_plan"] + 0.1
    assert r["replans"] >= 5 and r["replan_median_ms"] > 0
    _png(tmp_path / "mpc_push.png")


def test_sweep_rows_equal_in_process_and_on_dask_and_codesign_beats_the_grid(tmp_path):
    import sweep_dask as ex
    r = ex.main(["--quick", "--out", str(tmp_path), "--workers", "2"])
    assert len(r["workers_dask"]) >= 1 and all(r["workers_dask"])
    assert r["status"] == r["status_dask"] and set(r["status"]) == {"CONVERGED"}
    # the same deterministic solves, whichever process ran them
    np.testing.assert_allclose(r["J_dask"], r["J"], rtol=1e-9)
    np.testing.assert_allclose(r["durations_dask"], r["durations"], rtol=1e-9)
    # the co-design optimum: between the best grid cell's neighbours, no worse than it
    kappa, J = np.array(r["kappa"]), np.array(r["J"])
    best = int(np.argmin(J))
    assert kappa[max(best - 1, 0)] <= r["kappa_codesign"] <= kappa[min(best + 1, len(J) - 1)]
    assert r["codesign_success"]
    assert r["J_codesign"] <= J.min() + 1e-9
    _png(tmp_path / "sweep_dask.png")


def test_a_collapsed_trust_radius_away_from_the_optimum_is_not_converged():
    """Issue 14 item 3: from these durations the outer loop's radius collapsed with the
    stance duration unmoved (dJ/dlog tau_stance = -0.71, J 2.479 vs the closed form's 2.284)
    and the solve said CONVERGED; since issue 15 such a collapse first restarts the outer
    loop from a full inner solve (temporal.loop.MAX_RESTARTS, NO_PROGRESS after them,
    tests/test_temporal_accuracy.py) and its gradients are corrected for the inner solves'
    errors: from there it now reaches the optimum of the nominal start. Either way a
    CONVERGED temporal solve has a gradient below STATIONARY_GRADIENT * |J|."""
    import stiffopt as so
    from stiffopt.temporal.updates import STATIONARY_GRADIENT
    import hopping_point_mass as ex
    prob = ex.make_problem((20, 40, 20))
    good = so.solve_spatiotemporal(prob)
    assert good.status == so.Status.CONVERGED
    assert np.abs(good.info["gradient"]).max() <= STATIONARY_GRADIENT * abs(good.cost)
    was_stuck = so.solve_spatiotemporal(prob, durations=[0.218, 0.348, 0.261])
    g = np.abs(was_stuck.info["gradient"])
    assert was_stuck.status in (so.Status.CONVERGED, so.Status.NO_PROGRESS)
    if was_stuck.status == so.Status.CONVERGED:
        assert g.max() <= STATIONARY_GRADIENT * abs(was_stuck.cost)
        assert was_stuck.cost == pytest.approx(good.cost, rel=1e-6)
        np.testing.assert_allclose(was_stuck.durations, good.durations, rtol=1e-3)
    else:
        assert g.max() > STATIONARY_GRADIENT * abs(was_stuck.cost)
