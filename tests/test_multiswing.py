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


@pytest.mark.slow
def test_multiphase_beats_sequential_at_fixed_times():
    import stiffopt as so
    mp, u_init, multi = ms.solve_chain(dt=0.01)
    seq, _ = so.solve_sequential(mp, u_init, options=ms.SOLVER_OPTIONS)
    assert multi.cost < seq.cost
    assert ms.grasp_errors(multi, mp)[-1] < 0.01 < ms.grasp_errors(seq, mp)[-1]
