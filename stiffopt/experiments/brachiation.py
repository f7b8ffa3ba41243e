"""Moved to :mod:`stiffopt.problems.brachiation` (problem builders live apart from the
experiments); this name stays for existing imports."""
from ..problems.brachiation import *  # noqa: F401,F403
from ..problems.brachiation import (D_START, D_TARGET, INTEGRATOR, N_STEPS, QT,  # noqa: F401
                                    R1, R2, SOLVER_OPTIONS, T_NOMINAL, actuator_profiles,
                                    dynamics_fixed, dynamics_variable, gripper_cost,
                                    gripper_error, gripper_offset, initial_fixed, make_params,
                                    running_fixed, running_variable, swing_problem)
