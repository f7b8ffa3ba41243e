"""stiffopt: spatio-temporal optimal control of hybrid robots with variable stiffness.

Implements Nakanishi, Radulescu, Braun & Vijayakumar, "Spatio-temporal stiffness
optimization with switching dynamics", Autonomous Robots 41 (2017).
"""
import jax as _jax

_jax.config.update("jax_enable_x64", True)

from .hybrid import (CostBreakdown, HybridProblem, Phase, ProblemData, Transition,  # noqa: E402
                     rollout, switching_times, total_cost, trajectory_cost)
from .ilqr import ILQROptions, Status  # noqa: E402
from .solution import Solution  # noqa: E402
from .solver import solve, solve_batch  # noqa: E402
from .temporal import (TemporalOptions, solve_spatiotemporal,  # noqa: E402
                       solve_spatiotemporal_batch)
from .sequential import solve_sequential  # noqa: E402
from .io import load, save_solution  # noqa: E402

__version__ = "0.1.0"

__all__ = ["HybridProblem", "Phase", "Transition", "ProblemData", "CostBreakdown", "rollout",
           "total_cost", "trajectory_cost", "switching_times", "ILQROptions", "Status",
           "Solution", "solve", "solve_batch", "TemporalOptions", "solve_spatiotemporal",
           "solve_spatiotemporal_batch", "solve_sequential", "load", "save_solution",
           "__version__"]
