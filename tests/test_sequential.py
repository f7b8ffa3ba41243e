"""Sequential (eqs. 10-11) against multi-phase optimization."""
import numpy as np
import pytest

import stiffopt as so
from lq import random_params, switched_problem


def test_sequential_is_never_better_than_multiphase_and_matches_by_hand():
    rng = np.random.default_rng(7)
    prob = switched_problem(random_params(rng, 3, 2), rng.normal(size=3))
    multi = so.solve(prob, options=so.ILQROptions(tol=1e-12))
    seq, parts = so.solve_sequential(prob, options=so.ILQROptions(tol=1e-12))
    assert seq.cost >= multi.cost - 1e-9
    assert seq.cost > multi.cost * (1 + 1e-6)  # the via point trades off against phase 1
    # phase 0 of the sequential solution minimizes psi + running cost of phase 0 alone
    assert parts[0].cost == pytest.approx(seq.cost_terms["via"][0] + seq.cost_terms["running"][0],
                                          rel=1e-9)
    # the second phase starts from the reset of the first phase's end
    from lq import reset
    np.testing.assert_allclose(seq.x[1][0], np.asarray(reset(seq.x[0][-1], prob.params)),
                               atol=1e-10)
