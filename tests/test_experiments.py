"""Quick versions of the paper's brachiation experiments (Sect. 4), with stated tolerances."""
import numpy as np
import pytest

from stiffopt.experiments import swing


@pytest.fixture(scope="module")
def quick_swing():
    return swing.run_swing(quick=True)


def test_quick_swing_reproduces_paper_within_tolerance(quick_swing):
    r = quick_swing["results"]
    assert r["status"] == "CONVERGED"
    # paper: T* = 0.806 s, J = 2.979 (N = 100 RK4 here; the full run uses N = 400)
    assert r["T_opt"] == pytest.approx(0.806, rel=0.03)
    assert r["J_opt"] == pytest.approx(2.979, rel=0.03)
    assert r["final_error_m"] < 0.01
    # the commands work on the continuous robot (adaptive DOP853 replay)
    assert r["replay_error_m"] < 0.01 and r["replay_feedback_error_m"] < 0.01
    assert r["replay_cost"] == pytest.approx(r["J_opt"], rel=0.01)


def test_temporal_optimum_sits_at_minimum_of_fixed_T_curve(quick_swing):
    r = quick_swing["results"]
    J = {d["T"]: d["J"] for d in r["dense_T"]}
    assert all(r["J_opt"] <= j * (1 + 1e-6) for j in J.values())
    best = min(J, key=J.get)
    assert abs(best - r["T_opt"]) <= 0.05  # quick grid step


@pytest.mark.slow
def test_quick_fixed_stiffness_costs_more():
    r = swing.run_stiffness(quick=True)["results"]
    assert r["J_fixed"] > 2 * r["J_variable"]
    assert r["J_fixed"] == pytest.approx(9.528, rel=0.03)
    assert 0.0 <= r["u2_fixed"] <= np.pi / 2
