r"""Temporal optimization of switching instants and final time (eqs. 28-32, Algorithm 1).

Each phase gets a scaling factor :math:`\beta_j`, :math:`\Delta t'_j = \Delta t_j/\beta_j`
(eq. 29), so that its duration is :math:`\tau_j = \tau_j^{nom}/\beta_j` and the switching
instants and final time follow by eqs. 31-32. Algorithm 1 alternates an iLQR solve of the
controls at fixed :math:`\beta` (run to convergence, warm-started from the previous
controls, which keep their step index while the grid stretches) with an update of
:math:`\beta`.

Follow the durations through the package:

* :mod:`~stiffopt.temporal.options` -- :class:`TemporalOptions`, validated by ``resolve``
  into the static outer variables and update rule and the traced settings;
* :mod:`~stiffopt.temporal.variables` -- the one vector ``v`` of the loop (log free
  durations, then free parameters): ``pack`` from and ``unpack`` into a
  :class:`~stiffopt.ProblemData`; :math:`\beta` as a view of it;
* :mod:`~stiffopt.temporal.sensitivities` -- the exact gradient and Hessian of the optimal
  cost :math:`J^*(v)` (augmented model, costates);
* :mod:`~stiffopt.temporal.updates` -- the outer update rules (``init/propose/update``):
  the paper's gradient step of eq. 30 and the quasi-Newton trust region (default);
* :mod:`~stiffopt.temporal.inner` -- the inner solves at a fixed timing: their warm start,
  how precisely each must end, and their time limit (chunks polled from Python);
* :mod:`~stiffopt.temporal.loop` -- the loop itself (first solve, outer step, final gains),
  run from Python by :func:`stiffopt.driver.drive` or traced whole for a batch;
* :mod:`~stiffopt.temporal.solve` -- :func:`solve_spatiotemporal` and
  :func:`solve_spatiotemporal_batch`;
* :mod:`~stiffopt.temporal.joint` -- the alternative to the loop
  (``TemporalOptions(method="joint")``): the durations as free parameters of one iLQR on a
  time-scaled problem (parameterized DDP), no outer loop at all.

Everything inside the loop is a pure JAX function (``lax.while_loop``), so a whole
spatio-temporal solve can be ``vmap``-ed over a batch of problem data.
"""
from .loop import OuterState
from .options import OuterSettings, TemporalOptions
from .sensitivities import optimal_cost_derivatives, outer_derivatives, outer_gradient
from .solve import BATCH_MODES, solve_spatiotemporal, solve_spatiotemporal_batch
from .updates import METHODS, GradientStep, QuasiNewton
from .variables import OuterVariables

__all__ = ["TemporalOptions", "solve_spatiotemporal", "solve_spatiotemporal_batch",
           "optimal_cost_derivatives", "outer_derivatives", "outer_gradient", "OuterState",
           "OuterSettings", "OuterVariables", "GradientStep", "QuasiNewton", "METHODS",
           "BATCH_MODES"]
