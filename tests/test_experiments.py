"""Quick versions of the paper's brachiation experiments (Sect. 4), with stated tolerances."""
import numpy as np
import pytest

from stiffopt.experiments import swing
from stiffopt.status import Status


@pytest.fixture(scope="module")
def quick_swing():
    return swing.run_swing(quick=True)


def test_quick_swing_reproduces_paper_within_tolerance(quick_swing):
    r = quick_swing["results"]
    assert r["status"] == "CONVERGED"
    # paper: T* = 0.806 s, J = 2.979 (N = 100 RK4 here; the full run uses N = 400)
    assert r["T_f"] == pytest.approx(0.806, rel=0.03)
    assert r["J"] == pytest.approx(2.979, rel=0.03)
    assert r["final_error_m"] < 0.01
    # the commands work on the continuous robot (adaptive DOP853 replay)
    assert r["replay_error_m"] < 0.01 and r["replay_feedback_error_m"] < 0.01
    assert r["replay_cost"] == pytest.approx(r["J"], rel=0.01)


def test_temporal_optimum_sits_at_minimum_of_fixed_T_curve(quick_swing):
    r = quick_swing["results"]
    J = {d["T"]: d["J"] for d in r["dense_T"]}
    # every fixed-T solve says how it ended, by name (results.json is read by people)
    assert all(d["status"] in Status.__members__ for d in r["dense_T"])
    assert all(r["J"] <= j * (1 + 1e-6) for j in J.values())
    T = np.array(sorted(J))
    Jv = np.array([J[t] for t in T])
    i = int(np.argmin(Jv))
    assert 0 < i < len(T) - 1, "the fixed-T minimum must be inside the grid"
    assert T[i - 1] < r["T_f"] < T[i + 1]          # bracketed by the grid minimum
    # the vertex of the parabola through the three grid points around the minimum lands
    # within 0.4 of the 0.05 s grid step of the temporal optimum (measured: 0.796 against
    # T* = 0.806 s; the curve is not symmetric about its minimum)
    a, b, _ = np.polyfit(T[i - 1:i + 2], Jv[i - 1:i + 2], 2)
    assert a > 0 and abs(-b / (2 * a) - r["T_f"]) < 0.02, (-b / (2 * a), r["T_f"])


def test_quick_fixed_stiffness_costs_more():
    r = swing.run_stiffness(quick=True)["results"]
    assert r["J_fixed"] > 2 * r["J_variable"]
    assert r["J_fixed"] == pytest.approx(9.528, rel=0.03)
    assert 0.0 <= r["u2_fixed"] <= np.pi / 2


def test_batched_range_sweep_separates_reachable_from_unreachable():
    """A 2-target version of the reachable-range sweep (vmap over the whole Algorithm 1)."""
    import jax.numpy as jnp

    from stiffopt import solve_spatiotemporal_batch
    from stiffopt.hybrid import batch_data
    from stiffopt.experiments import brachiation as bx
    from stiffopt.models import brachiator as br
    prob = bx.swing_problem(N=100)
    base = prob.data()
    targets = np.array([0.46, 0.65])
    data = batch_data(base, 2)
    data.params["target"] = jnp.stack([jnp.array([d, 0.0, 0.0, 0.0]) for d in targets])
    runs = {mode: solve_spatiotemporal_batch(prob, data, (jnp.zeros((2, 100, 2)),),
                                             temporal=swing.TEMPORAL, options=bx.SOLVER_OPTIONS,
                                             mode=mode) for mode in ("vmap", "loop")}
    for st, durs in runs.values():
        err = [float(np.hypot(*(np.asarray(br.gripper(st.inner.xs[0][i, -1],
                                                      base.params["robot"]))[:2]
                               - [targets[i], 0.0]))) for i in range(2)]
        assert err[0] < 0.01 < err[1]          # paper: 0.46 m reachable, 0.65 m not
        assert durs[0, 0] == pytest.approx(0.806, rel=0.03)
    # the batched program and the loop over the unbatched solver are the same algorithm; they
    # round differently, so their final steps differ within the outer tolerance (1e-5 in
    # log duration; measured 2.5e-5 relative on the unreachable target's flat optimum)
    (sv, dv), (sl, dl) = runs["vmap"], runs["loop"]
    np.testing.assert_allclose(dv, dl, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(sv.cost), np.asarray(sl.cost), rtol=1e-5)
    with pytest.raises(ValueError, match="mode"):
        solve_spatiotemporal_batch(prob, data, (jnp.zeros((2, 100, 2)),), mode="threads")
