"""Outcome of a solve: :class:`Status` and its readable messages, in one place.

For iLQR ``CONVERGED`` means a stationary point (the reduction the local model predicts
along the step below ``tol * |J|``); ``STALLED`` a stop after many accepted steps without
progress; ``NO_PROGRESS`` the outer loop's step or trust radius collapsed away from a
stationary timing; ``ABOVE_REFERENCE`` an inner solve of the outer loop stopped above the cost its
step had to beat (internal); ``INFEASIBLE`` a multiple-shooting solve (``x_init``) stopped
with gaps open (:mod:`stiffopt.shooting`); ``COST_JUMP`` a failed line search at a jump of
the cost (the increase of its shortest trial steps does not vanish with the step).
``INDEFINITE_GAINS`` flags feedback gains computed with
:math:`Q_{uu}` replaced by the identity; ``NON_FINITE`` also covers a non-finite gain or
state in a finished solve (its message then names the phase and node).

Inside compiled code a status is an ``int32`` (``RUNNING = -1`` while iterating, else a
:class:`Status` value); :data:`MESSAGES` explains each final one. Every solver (fixed-time,
temporal, sequential, batched) reports through these.
"""
from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Outcome of a solve; ``MESSAGES[status]`` is the readable explanation. Printed (``str``,
    f-strings) as its name, ``CONVERGED``, not as the integer (Python 3.11's ``IntEnum``
    prints ``0``); it still compares and converts as that integer."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    LINE_SEARCH_FAILED = 2
    NON_FINITE = 3
    INTERRUPTED = 4
    NO_PROGRESS = 5
    INDEFINITE_GAINS = 6
    STALLED = 7
    ABOVE_REFERENCE = 8
    INFEASIBLE = 9
    COST_JUMP = 10

    def __str__(self) -> str:
        return self.name

    def __format__(self, spec: str) -> str:
        # f"{status}" as its name (also with a width or alignment, f"{status:>12}"); a
        # numeric spec (f"{status:d}", ":.1f", ":03") formats the integer, as before
        numeric = bool(spec) and (spec[-1] in "bcdoxXneEfFgG%" or spec.lstrip("<>=^+- ")
                                  .startswith("0"))
        return format(int(self), spec) if numeric else format(self.name, spec)


RUNNING = -1
"""Status code of a solve still iterating (never returned to the user)."""

MESSAGES = {
    Status.CONVERGED: ("converged: stationary point (the reduction the local model "
                       "predicts along the step, the Newton decrement without "
                       "regularization, is below tol * |J|, or the steps stalled where the "
                       "unregularized Newton decrement is below stall_stationary * |J|; for "
                       "the outer loop: its step or trust radius below its tol at a timing "
                       "whose quasi-Newton step and gradient are small, or, once a collapse "
                       "has switched it to finite differences of J*, a timing whose "
                       "finite-difference Newton step and gradient are small)"),
    Status.MAX_ITERATIONS: "stopped at the maximum number of iterations before convergence",
    Status.LINE_SEARCH_FAILED: ("no step size reduced the cost even at the largest "
                                "regularization (a trial whose rollout is not finite, NaN or "
                                "inf in the dynamics or costs at the states it visits, "
                                "counts as no reduction); the result is the best iterate "
                                "found"),
    Status.NON_FINITE: ("the initial rollout is not finite (NaN or inf in the dynamics or "
                        "cost); fix the initial guess or the model"),
    Status.INTERRUPTED: "interrupted by the user; the result is the best iterate so far",
    Status.NO_PROGRESS: ("the outer loop made no further progress: its step or trust radius "
                         "shrank below tol on rejected steps at a timing not shown stationary "
                         "(its quasi-Newton step or its gradient still large: see "
                         "info['gradient']), after a restart that measured the gradient by "
                         "finite differences of J*; the result is that timing, re-solved at "
                         "the full inner tolerance"),
    Status.INDEFINITE_GAINS: ("the feedback gains at the final trajectory come from some "
                              "Q_uu that was not positive definite even at the largest "
                              "regularization (replaced by the identity): the feedback law "
                              "is not the optimal one"),
    Status.STALLED: ("stalled: stall_iter accepted steps in a row each lowered the cost by "
                     "less than stall_tol * |J| while the expected reduction stayed above "
                     "tol * |J| (slow convergence, or a non-smooth cost such as a wrapped "
                     "angle); the result is the last iterate, not shown stationary"),
    Status.ABOVE_REFERENCE: ("an inner solve of the outer loop stopped above the cost it had "
                             "to beat once the reduction its model still predicts was small "
                             "against the gap: the outer step is rejected (internal to "
                             "Algorithm 1's loop, never a final status)"),
    Status.COST_JUMP: ("the line search failed where even the shortest steps raised J by "
                        "as much as steps 8 times longer (an increase that does not vanish "
                        "with the step): a jump of the cost (e.g. a node on the jump of a "
                        "wrapped angle: make the cost continuous, 1 - cos instead of a "
                        "wrapped angle's square), or a smooth cost whose closed-loop "
                        "rollouts leave the local model at any step length (feedback gains "
                        "that drive the controls to their bounds, a very stiff cost: try "
                        "the default control-space regularization, a smaller cost scale "
                        "or a better initial guess); the result is the best iterate, not "
                        "shown stationary"),
    Status.INFEASIBLE: ("a multiple-shooting solve (x_init) stopped with gaps between its "
                        "shooting nodes still open: the states are not a rollout of the "
                        "controls, so the result is no feasible trajectory (more iterations, "
                        "or a guess closer to the dynamics)"),
}


def batch_status(outer: int, inner: int) -> Status:
    """The status of a temporal solve (one, or one element of a batch) from its outer and
    inner status codes: the outer one, or the inner one where the outer loop converged on
    an unconverged inner solve (:func:`stiffopt.solve_spatiotemporal`, the multistart, the
    range experiment); a code still ``RUNNING`` is ``MAX_ITERATIONS``."""
    inner_s = Status.MAX_ITERATIONS if inner == RUNNING else Status(inner)
    s = Status.MAX_ITERATIONS if outer == RUNNING else Status(outer)
    return inner_s if s == Status.CONVERGED and inner_s != Status.CONVERGED else s
