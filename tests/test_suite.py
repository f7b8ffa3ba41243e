"""The benchmark suite's problems, small, against peer optima computed once and committed.

Each problem of ``benchmarks/suite`` (at the CI sizes of ``all_problems(small=True)`` and
one swing task at N = 50) is solved by stiffopt with its default options, as a new user
would (``solve`` for fixed times, ``solve_spatiotemporal`` for free ones); its status must be
CONVERGED and its J within 0.5 % of the best J any peer reached from the same guess
(tests/data/suite_peer_optima.json, with the command that computed it). Where stiffopt does
not get there today the assert is a strict xfail naming the item of issue 15 that must fix
it, so it turns into a failure (XPASS) once the solver does.
"""
import functools
import json
import sys
from pathlib import Path

import pytest

import stiffopt as so

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from suite import problems, swing  # noqa: E402
from suite.peer_optima import CI_SWING  # noqa: E402

PEERS = json.loads((ROOT / "tests" / "data" / "suite_peer_optima.json").read_text())
REACH = 0.005
SWING = swing.task_name(*CI_SWING[0], CI_SWING[1])
SLOW = {"bounce", "via3", SWING}
"""Multi-phase temporal solves and the swing compile for 30-60 s each on 2 cores: slow."""


def _marks(name, xfails):
    m = [pytest.mark.slow] if name in SLOW else []
    if name in xfails:
        m.append(pytest.mark.xfail(strict=True, reason=xfails[name]))
    return m


STATUS_XFAIL = {
    "trajax_cartpole": "issue 15 item 1: MAX_ITERATIONS at the 200-iteration cap (J 35508, "
                       "still creeping with 1000): the terminal angle ended past the jump of "
                       "the wrapped-angle cost, where its gradient points away from the goal; "
                       "which side a path ends on is decided by rounding (docs/findings.md, "
                       "session 31)",
}
COST_XFAIL = {
    "pendulum": "issue 15 item 4: a local optimum in T and u (J 68.8 at T 3.54 s, gradient "
                "2e-4); started at IPOPT's T 3.60 s stiffopt itself reaches J 7.3 at T 4.74 s",
    "cartpole_free": "issue 15 items 2, 4: CONVERGED at J 51.2, T 3.16 s, a worse local "
                     "optimum in T and u than IPOPT's (solve_multistart finds better ones)",
    "trajax_cartpole": "issue 15 item 1: J 35508 at the cap, against trajax's 101, on the wrong "
                       "side of the wrapped-angle cost's jump (see STATUS_XFAIL)",
}
NAMES = [sp.name for sp in problems.all_problems(small=True)] + [SWING]


@functools.lru_cache(maxsize=None)
def _solve(name):
    if name == SWING:
        (ds, dt), N = CI_SWING
        return so.solve_spatiotemporal(swing.stiffopt_problem(ds, dt, N), swing.GUESS,
                                       progress=False)
    sp = {p.name: p for p in problems.all_problems(small=True)}[name]
    assert [p.num_steps for p in sp.phases] == PEERS["problems"][name]["num_steps"]
    prob = sp.stiffopt_problem()
    if sp.free_time:
        return so.solve_spatiotemporal(prob, sp.guess, progress=False)
    return so.solve(prob, sp.guess)


def test_peer_optima_file_records_its_command_and_covers_every_problem():
    assert "peer_optima.py" in PEERS["command"]
    assert set(NAMES) == set(PEERS["problems"])
    for name, e in PEERS["problems"].items():
        assert e["best_J"] is not None, name


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n, STATUS_XFAIL)) for n in NAMES])
def test_suite_problem_converges(name):
    sol = _solve(name)
    assert sol.status == so.Status.CONVERGED, (sol.status.name, sol.iterations)


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n, COST_XFAIL)) for n in NAMES])
def test_suite_problem_reaches_the_best_peer_cost(name):
    sol = _solve(name)
    best = PEERS["problems"][name]["best_J"]
    assert sol.cost <= best + REACH * abs(best), (sol.cost, best, sol.durations.tolist())


MULTISTART_NEEDED = [n for n in ("pendulum", "cartpole_free") if n in COST_XFAIL]
"""The free-time problems whose single start ends in a worse local optimum than a peer's
(COST_XFAIL, issue 15 item 4): the issue's target allows a multi-start of <= 8 starts."""


@pytest.mark.parametrize("name", MULTISTART_NEEDED)
def test_multistart_of_eight_reaches_the_best_peer_cost_where_one_start_does_not(name):
    """``solve_multistart`` with 8 log-spaced start durations (its default grid, the same
    zero control guess) ends CONVERGED at or below the best peer J, and among its distinct
    optima is a worse one (the valley the single start of the test above ends in)."""
    sp = {p.name: p for p in problems.all_problems(small=True)}[name]
    res = so.solve_multistart(sp.stiffopt_problem(), 8, sp.guess)
    best = PEERS["problems"][name]["best_J"]
    assert res.best.status == so.Status.CONVERGED, res.best.status.name
    assert res.best.cost <= best + REACH * abs(best), (res.best.cost, best)
    assert res.optima[0].cost == pytest.approx(res.best.cost, rel=1e-6)
    single = _solve(name)
    assert any(abs(o.cost - single.cost) <= 1e-3 * abs(single.cost) for o in res.optima[1:]), \
        ([o.cost for o in res.optima], single.cost)


def test_state_space_regularization_keeps_the_acrobot_from_creeping():
    """The small acrobot's free-time solve with the default control-space regularization
    creeps (damped steps whose gains shrink towards an open-loop step); with the suite's
    ``STATE_REG`` (Tassa's state-space regularization) it ends CONVERGED in fewer than half
    the inner iterations, at a J no worse than 0.5 % above the default's (session 20: 1330
    against 514 iterations, J 0.89 of the default's)."""
    from suite.run import STATE_REG
    sp = {p.name: p for p in problems.all_problems(small=True)}["acrobot"]
    default = _solve("acrobot")
    sol = so.solve_spatiotemporal(sp.stiffopt_problem(), sp.guess, progress=False,
                                  options=STATE_REG)
    assert sol.status == so.Status.CONVERGED, (sol.status.name, sol.iterations)
    assert default.status == so.Status.CONVERGED, default.status.name
    assert sol.iterations < 0.5 * default.iterations, (sol.iterations, default.iterations)
    assert sol.cost <= default.cost * (1 + REACH), (sol.cost, default.cost)


def test_fixed_time_solve_computes_the_iterates_of_the_compiled_loop():
    """The fixed-time solve (chunks of iterations driven from Python, ``solver.jit_chunk``)
    and ``ilqr_loop`` (one compiled loop: the temporal solve's inner solves) run the same
    compiled iteration: on the small fixed-time cart-pole (113 iterations, the
    regularization engaged) the same controls, gains and cost to the last bit, with a
    callback that reads the state (one iteration per call) or without. (Before session 31
    the solve's step was compiled on its own and its controls differed from the loop's by
    1e-13 here, and on trajax's cart-pole its J by 244 against 35508.)"""
    import jax
    import numpy as np
    from stiffopt import driver, ilqr, solver
    sp = {p.name: p for p in problems.all_problems(small=True)}["cartpole_fixed"]
    prob = sp.stiffopt_problem()
    data, opts = prob.data(), solver.traced_options(so.ILQROptions())
    us = solver.initial_controls(prob, sp.guess)
    loop = jax.jit(lambda d, u: ilqr.ilqr_loop(prob, d, ilqr.ilqr_init(prob, d, u, opts), opts))
    ref = loop(data, us)
    for cbs in ((), (driver.EachStep(lambda s: None),)):
        sol = so.solve(prob, sp.guess, callbacks=cbs)
        assert sol.status == so.Status.CONVERGED and sol.iterations == int(ref.iteration) > 50
        assert max(h["mu"] for h in sol.history[1:]) > 0 and sol.cost == float(ref.cost)
        np.testing.assert_array_equal(sol.u[0], np.asarray(ref.us[0]))
        np.testing.assert_array_equal(sol.gains[0], np.asarray(ref.L[0]))


def test_casadi_formulation_evaluates_the_same_functions_as_stiffopt():
    """The IPOPT peer calls each problem's callables on CasADi numbers: dynamics, running,
    terminal, via and reset values equal the JAX ones at random points."""
    ca = pytest.importorskip("casadi")
    import numpy as np

    from suite.spec import casadi_ops
    M = casadi_ops()
    rng = np.random.default_rng(0)

    def same(a, b):
        np.testing.assert_allclose(np.asarray(ca.DM(a)).ravel(), np.asarray(b).ravel(),
                                   rtol=1e-12, atol=1e-12)

    for sp in problems.all_problems(small=True):
        jp = sp.stiffopt_problem().data().params
        for _ in range(3):
            x, u = rng.normal(size=sp.state_dim), rng.normal(size=sp.control_dim)
            xd, ud = ca.DM(x), ca.DM(u)
            for ph in sp.phases:
                same(ph.dynamics(xd, ud, sp.params, M), ph.dynamics(x, u, jp))
                same(ph.running(xd, ud, sp.params, M), ph.running(x, u, jp))
            same(sp.terminal(xd, sp.params, M), sp.terminal(x, jp))
            for reset, via in sp.transitions:
                if reset is not None:
                    same(reset(xd, sp.params, M), reset(x, jp))
                if via is not None:
                    same(via(xd, sp.params, M), via(x, jp))
