"""What the session-14 scripts share: the saved plan with its problem and the study's
options, and the parameters whose common factor the motion cannot show."""
from stiffopt.experiments import multiswing as ms
from stiffopt.experiments import robustness as R
from stiffopt.io import load

MECHANICAL = tuple(p for p in ms.ROBUST_SPREAD if p.startswith("robot.") or p == "act.kappa")
"""The seven mechanical parameters (masses, inertias, frictions, the spring constant):
scaling them together leaves the equations of motion as they are."""


def setup(plan):
    """``(mp, sol, opts, opts_delayed)``: the multi-swing at the study's step, the plan saved
    by plan.py, and the study's MPC options (:func:`robustness.multiswing_options`)."""
    mp = ms.multiswing_problem(R.FULL["ms_dt"], ms.W_Q)
    return (mp, load(plan), *R.multiswing_options(R.FULL))
