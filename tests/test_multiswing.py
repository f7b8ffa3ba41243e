"""Multi-phase brachiation (Sect. 5): problem assembly facts and the fixed-time comparison."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stiffopt.experiments import multiswing as ms
from stiffopt.models import brachiator as br


def test_problem_structure_and_grasp_costs():
    prob = ms.multiswing_problem(dt=0.05)
    assert prob.num_phases == 3 and len(prob.transitions) == 2
    p = prob.params
    # the via cost vanishes at the grasp posture of bar 1 (gripper on the bar at rest)
    q1, q2 = br.hanging_posture(0.40, p["robot"])
    grasp = jnp.array([-q1, -q2, 0, 0, 0, 0, 0, 0.0])  # mirror: gripper at (+0.40, 0)
    assert float(ms.via_bar1(grasp, p)) == pytest.approx(0.0, abs=1e-20)
    # the handhold map's Jacobian is Gamma of eq. 43 at any state
    x = jnp.asarray(np.random.default_rng(0).normal(size=8))
    G = jax.jacfwd(lambda z: ms.handhold(z, p))(x)
    np.testing.assert_array_equal(np.asarray(G)[[0, 1, 4, 5, 6, 7]],
                                  br.HANDHOLD_GAMMA[[0, 1, 4, 5, 6, 7]])
    # after the reset the robot hangs from bar 1 and the next target is 0.42 m ahead
    xp = ms.handhold(grasp, p)
    y = np.asarray(br.gripper(xp, p["robot_flipped"]))
    np.testing.assert_allclose(y[:2], [-0.40, 0.0], atol=1e-12)
    # joint-limit penalty only in the swing-up phase
    u = jnp.zeros(2)
    bent = jnp.zeros(8).at[1].set(2.0)
    assert float(ms.running_swingup(bent, u, p)) > float(ms.running(bent, u, p))


def test_pumping_law_brings_the_energy_of_a_grasp():
    us = ms.pumping_controls(260, 5.2)
    p = ms.params()
    prob = ms.swingup_problem(dt=0.02)
    import stiffopt as so
    xs = so.rollout(prob, prob.data(), (jnp.asarray(us),))[0]
    E = np.array([float(br.energy(x, p["robot"])) for x in xs])
    q1, q2 = br.hanging_posture(0.40, p["robot"])
    E_grasp = float(br.energy(jnp.array([q1, q2, 0, 0, 0, 0, 0, 0.0]), p["robot"]))
    assert E[0] == pytest.approx(-8.52, abs=0.01)
    assert E.max() > E_grasp - 0.5  # pumped to (about) the energy of the grasp posture


@pytest.fixture(scope="module")
def chain():
    """The quick (dt = 10 ms) initialization chain: pumping law, swing-up, multi-phase."""
    return ms.solve_chain(dt=0.01)


def test_multiphase_beats_sequential_at_fixed_times(chain):
    import stiffopt as so
    mp, u_init, multi = chain
    seq, parts = so.solve_sequential(mp, u_init, options=ms.SOLVER_OPTIONS)
    # measured (dt = 10 ms): every phase's solve CONVERGED (2, 100, 15 iterations), J 73.57
    assert [p.status for p in parts] == [so.Status.CONVERGED] * 3
    assert seq.status == so.Status.CONVERGED
    assert multi.cost < 0.8 * seq.cost
    assert ms.grasp_errors(multi, mp)[-1] < 0.01 < ms.grasp_errors(seq, mp)[-1]


def test_fixed_time_solves_end_converged(chain):
    """Issue 15: the chain's inner solves end CONVERGED, at a point a restart barely improves,
    and so do the solves at the other joint-limit weights started from it (continuation)."""
    import stiffopt as so
    from stiffopt import ilqr
    mp, _, multi = chain
    steps = multi.info["chain"]
    assert steps["swing-up alone"]["status"] == "CONVERGED", steps
    assert multi.status == so.Status.CONVERGED
    # a restart (regularization back at 0) finds little more: measured 1.9e-4 |J| in 62
    # iterations (the test fires on the regularized model's prediction, docs/findings.md)
    again = so.solve(mp, [np.asarray(u) for u in multi.u], options=ms.SOLVER_OPTIONS)
    assert again.status == so.Status.CONVERGED
    assert 0.0 <= multi.cost - again.cost < 1e-3 * multi.cost
    before = ilqr.jit_step._cache_size()
    for w in (100.0, 1000.0):   # measured: CONVERGED, J 43.09 / 60.17 (309 / 222 iterations)
        p2 = ms.multiswing_problem(dt=0.01, w_q=w)
        sol = so.solve(p2, [np.asarray(u) for u in multi.u], options=ms.SOLVER_OPTIONS)
        assert sol.status == so.Status.CONVERGED, (w, sol.status)
        # a weaker penalty from the same start can only cost less (descent), a stiffer more
        assert (sol.cost < multi.cost) == (w < ms.W_Q), (w, sol.cost)
    assert ilqr.jit_step._cache_size() == before    # the weight is a number: no recompile


def test_coarse_to_fine_chain_refines_the_coarse_solve():
    """``solve_chain`` at a step finer than ``coarse``: the coarse chain's solution, held
    over the finer steps, starts a solve at the fine step (measured at 20 -> 10 ms,
    w_q = 1000: 193 then 72 iterations, J 61.88 -> 62.99, both CONVERGED)."""
    import stiffopt as so
    mq, _, coarse = ms.solve_chain(dt=0.02, w_q=1000.0)
    mp, u_init, fine = ms.solve_chain(dt=0.01, w_q=1000.0, coarse=0.02)
    assert mp.num_steps == ms.multiswing_problem(dt=0.01).num_steps
    assert [u.shape[0] for u in u_init] == list(mp.num_steps)
    steps = fine.info["chain"]
    assert steps["dt"] == 0.02 and steps["multi-phase"]["J"] == coarse.cost
    assert coarse.status == fine.status == so.Status.CONVERGED
    # the refined start is the coarse motion on the finer grid: J within a few % of the
    # coarse optimum, and the fine solve only lowers it
    from stiffopt import hybrid, ilqr
    us = tuple(jnp.asarray(u) for u in ms.refine_controls(coarse.u, mq, mp))
    data = mp.data()
    start = float(ilqr.jit_cost_breakdown(mp, data, hybrid.rollout(mp, data, us), us).total)
    assert abs(start - coarse.cost) < 0.05 * coarse.cost
    assert fine.cost <= start


def test_mismatch_study_on_the_multiphase_plan(chain):
    mp, _, multi = chain
    rob, raw = ms.robustness_study(mp, multi, samples=16, spreads=(0.01,), timings_ms=(10.0,))
    nominal = raw[("nominal", 0.0, "feedback")]
    # no mismatch: the batched rollout (2 RK4 sub-steps) lands where the plan does
    # (measured: 5.2e-7 m largest difference on grasp errors of 1.8-10.8 mm)
    np.testing.assert_allclose(nominal[0], ms.grasp_errors(multi, mp), atol=1e-5)
    fb = raw[("parameters", 0.01, "feedback")].max(axis=1)
    ol = raw[("parameters", 0.01, "open loop")].max(axis=1)
    assert np.median(fb) < 0.5 * np.median(ol)     # the feedback law earns its keep
    names = {(r["perturbation"], r["controller"]) for r in rob["rows"]}
    assert ("parameters", "feedback, state-triggered") in names
    assert ("timing", "feedback, state-triggered") not in names


def test_state_triggered_grasp_simulation_runs_the_phases_in_order(chain):
    mp, _, multi = chain
    ev = ms.event_grasp_simulation(mp, multi, radius=0.03)
    # measured: all three bars grasped 27, 29 and 35 ms after the planned instants, with
    # gripper errors 4.4, 2.0 and 1.3 mm
    assert ev["success"] and [g["bar"] for g in ev["grasps"]] == [1, 2, 3]
    for g in ev["grasps"]:
        assert g["grasped"] and abs(g["t"] - g["t_planned"]) < 0.1, g
        assert g["error_m"] < ev["radius_m"], g
    t = [g["t"] for g in ev["grasps"]]
    assert t[0] < t[1] < t[2]


def test_refined_controls_reproduce_the_coarse_motion():
    """Coarse to fine: the dt = 10 ms controls held over two 5 ms steps drive the dt = 5 ms
    model through nearly the same motion (RK4 at both step sizes, same zero-order hold)."""
    from stiffopt import hybrid
    coarse, fine = ms.multiswing_problem(dt=0.02), ms.multiswing_problem(dt=0.01)
    u = ms.pumping_controls(coarse.num_steps[0], ms.T_NOMINAL[0])
    us = [u[:, :], np.zeros((coarse.num_steps[1], 2)), np.zeros((coarse.num_steps[2], 2))]
    uf = ms.refine_controls(us, coarse, fine)
    assert [a.shape[0] for a in uf] == list(fine.num_steps)
    np.testing.assert_array_equal(uf[0][::2], us[0])
    np.testing.assert_array_equal(uf[0][1::2], us[0])
    xc = hybrid.rollout(coarse, coarse.data(), tuple(jnp.asarray(a) for a in us))
    xf = hybrid.rollout(fine, fine.data(), tuple(jnp.asarray(a) for a in uf))
    # the same swing-up at every coarse node (the fine grid has every other node extra);
    # measured: 1.2e-3 largest difference of angles and rates whose largest value is 16
    np.testing.assert_allclose(np.asarray(xf[0][::2][:, :4]), np.asarray(xc[0][:, :4]),
                               atol=5e-3)
    with pytest.raises(ValueError, match="divide"):
        ms.refine_controls(us, fine, ms.multiswing_problem(dt=0.015))


@pytest.mark.slow
def test_experiment_resolution_solves_end_converged():
    """Issue 15 at the experiment's dt = 5 ms: the coarse-to-fine chain at w_q = 300 and the
    continuations to w_q = 100 and 1000 end CONVERGED (measured: 240, 232 and 718
    iterations, J 47.87 / 43.15 / 60.75; `benchmarks/multiswing_chain.py`)."""
    import stiffopt as so
    mp, u_init, multi = ms.solve_chain(dt=0.005)
    assert multi.status == so.Status.CONVERGED, multi.info["chain"]
    assert all(c["status"] == "CONVERGED" for c in multi.info["chain"].values()
               if isinstance(c, dict)), multi.info["chain"]
    for w in (100.0, 1000.0):
        p2 = ms.multiswing_problem(dt=0.005, w_q=w)
        sol = so.solve(p2, [np.asarray(u) for u in multi.u], options=ms.SOLVER_OPTIONS)
        assert sol.status == so.Status.CONVERGED, (w, sol.status)
        assert max(ms.grasp_errors(sol, p2)) < 0.01     # every grasp within the 1 cm hand
    seq, parts = so.solve_sequential(mp, u_init, options=ms.SOLVER_OPTIONS)
    assert seq.status == so.Status.CONVERGED, [p.status for p in parts]
    assert multi.cost < seq.cost


def test_temporal_result_prefers_a_converged_solve():
    from types import SimpleNamespace as S

    from stiffopt import Status
    sols = {"capped": S(status=Status.MAX_ITERATIONS, cost=41.59),
            "kink": S(status=Status.NO_PROGRESS, cost=41.45),
            "converged": S(status=Status.CONVERGED, cost=41.70),
            "converged, worse": S(status=Status.CONVERGED, cost=42.0)}
    assert ms.pick_result(sols) == "converged"
    del sols["converged"], sols["converged, worse"]
    assert ms.pick_result(sols) == "kink"      # none converged: the lowest J


def test_the_lowest_capped_temporal_solve_is_continued_to_the_analytic_optimum():
    """continue_capped on a rest-to-rest double integrator (J = 12 D^2/T^3 + w T, T* =
    (36 D^2/w)^(1/4) = 2.449 s from T = 2 s: 0.2 in log T, four trust-radius steps of 0.05):
    the lowest-J solve, stopped at a 2-step cap, is continued while it ends at its cap, and
    the last continuation is CONVERGED at T*; a CONVERGED lowest J is left alone."""
    from types import SimpleNamespace as S

    from test_temporal import T_star, one_phase

    from stiffopt import Status
    from stiffopt.temporal import TemporalOptions, solve_spatiotemporal
    prob = one_phase(N=50)
    capped = solve_spatiotemporal(prob, temporal=TemporalOptions(trust_radius=0.05, tol=1e-5,
                                                                 max_outer=2),
                                  options=ms.SOLVER_OPTIONS)
    assert capped.status == Status.MAX_ITERATIONS
    far = S(status=Status.CONVERGED, cost=capped.cost + 1.0)    # another start, worse
    out = ms.continue_capped(prob, {"near": capped, "far": far}, max_outer=2, times=5)
    names = [n for n in out if n.startswith("near, continued")]
    assert names[0] == "near, continued" and len(names) >= 2
    costs = [capped.cost] + [out[n].cost for n in names]
    assert all(b <= a + 1e-12 for a, b in zip(costs, costs[1:]))
    assert all(out[n].status == Status.MAX_ITERATIONS for n in names[:-1])
    last = out[names[-1]]
    assert last.status == Status.CONVERGED
    assert last.final_time == pytest.approx(T_star(1.0, 1.0), rel=5e-3)
    assert ms.pick_result(out) == names[-1]
    again = ms.continue_capped(prob, {"done": last, "far": far}, max_outer=2)
    assert set(again) == {"done", "far"}
