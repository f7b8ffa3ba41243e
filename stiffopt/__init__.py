"""stiffopt: spatio-temporal optimal control of hybrid robots with variable stiffness.

Implements Nakanishi, Radulescu, Braun & Vijayakumar, "Spatio-temporal stiffness
optimization with switching dynamics", Autonomous Robots 41 (2017).
"""
import os as _os

import jax as _jax

_jax.config.update("jax_enable_x64", True)


def _configure_compilation_cache():
    """Keep compiled solvers on disk between runs (JAX's persistent compilation cache), so
    that a problem compiled once loads in about a second the next time. Off with
    ``STIFFOPT_COMPILATION_CACHE=0``; the folder is ``STIFFOPT_CACHE_DIR`` (default
    ``~/.cache/stiffopt/jax``); a cache folder the user configured for JAX is left alone."""
    if _os.environ.get("STIFFOPT_COMPILATION_CACHE", "1").lower() in ("0", "off", "false", ""):
        return
    if _jax.config.jax_compilation_cache_dir:
        return
    d = _os.environ.get("STIFFOPT_CACHE_DIR") or _os.path.join(
        _os.path.expanduser("~"), ".cache", "stiffopt", "jax")
    _jax.config.update("jax_compilation_cache_dir", d)
    _jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


_configure_compilation_cache()

from .checks import watch_memory_maps as _watch_memory_maps  # noqa: E402

_watch_memory_maps()   # a warning before LLVM aborts at the kernel's limit of memory maps

from .hybrid import (CostBreakdown, HybridProblem, Phase, ProblemData, Transition,  # noqa: E402
                     rollout, switching_times, total_cost, trajectory_cost)
from .ilqr import ILQROptions  # noqa: E402
from .status import Status  # noqa: E402
from .solution import Solution  # noqa: E402
from .solver import solve, solve_batch  # noqa: E402
from .shooting import straight_line_guess  # noqa: E402
from .temporal import (TemporalOptions, solve_spatiotemporal,  # noqa: E402
                       solve_spatiotemporal_batch)
from .sequential import solve_sequential  # noqa: E402
from .multistart import LocalOptimum, MultistartResult, solve_multistart  # noqa: E402
from .codesign import CodesignResult, solve_codesign  # noqa: E402
from .io import load, save_solution  # noqa: E402
from . import calibrate  # noqa: E402  (the module: calibrate.calibrate, .Evaluation, ...)
from .mpc import MPCController, MPCOptions  # noqa: E402
from .estimation import ParameterEstimator  # noqa: E402

__version__ = "0.1.0"

__all__ = ["HybridProblem", "Phase", "Transition", "ProblemData", "CostBreakdown", "rollout",
           "total_cost", "trajectory_cost", "switching_times", "ILQROptions", "Status",
           "Solution", "solve", "solve_batch", "straight_line_guess", "TemporalOptions",
           "solve_spatiotemporal", "solve_spatiotemporal_batch", "solve_sequential",
           "solve_multistart", "MultistartResult", "LocalOptimum", "solve_codesign",
           "CodesignResult", "load", "save_solution", "calibrate", "MPCController",
           "MPCOptions", "ParameterEstimator", "__version__"]
