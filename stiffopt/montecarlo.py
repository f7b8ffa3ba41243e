r"""Batched robustness studies: a solution's commands run on perturbed models (``vmap``).

The optimizer plans on a nominal model; the robot it runs on differs. :func:`perturbed_rollouts`
runs the open-loop commands :math:`u_{opt}` or the feedback law
:math:`u = u_{opt,k} + L_{opt,k}(x_k - x_{opt,k})` (eq. 27, zero-order hold at the plan's
control rate, clipped to the control bounds) on a batch of models at once, with
time-based switching whose instants may also be perturbed:

* every sample has its own parameter pytree (same structure as the problem's), so masses,
  inertias, friction, actuator constants ... can all differ;
* the end of phase ``j`` may be moved by ``shifts[j]`` control steps (a late grasp holds the
  last command and gain of the phase; an early one cuts the phase short);
* the dynamics are integrated with RK4 at ``substeps`` sub-steps per control interval (finer
  than the planner's own step, so the mismatch of the discretization is part of the test).

Everything is one compiled function of the numbers (plan, parameters, shifts), ``vmap``-ed
over the samples; :func:`sample_parameters` draws uniform relative perturbations of named
leaves of a parameter pytree.
"""
from __future__ import annotations

import warnings
from functools import partial
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .checks import is_integer
from .hybrid import HybridProblem
from .phases import feedback_law, initial_state, phase_models, through_phases
from .solution import Solution, check_grid


BISECTIONS = 40
"""Bisection steps that locate a state-triggered switch inside its control interval."""


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _rollouts(problem: HybridProblem, max_shift: int, substeps: int, guards, data, plan,
              params_b, shifts_b, feedback):
    us, xs, Ls = plan

    def one(params, shifts):
        d = data._replace(params=params)
        models = phase_models(problem, d, integrator="rk4")

        def run_phase(j, model, x):
            N = problem.num_steps[j]
            h = model.dt / substeps
            g = None if guards is None else guards[j]

            def flow(x0, u, theta):
                """The state a fraction ``theta`` into a control interval from ``x0``."""
                return jax.lax.fori_loop(0, substeps,
                                         lambda _, z: model.F(z, u, h * theta, params), x0)

            def body(carry, k):
                x, done, n_done, x_pre, u_pre = carry
                i = jnp.minimum(k, N - 1)
                # past the planned end the last step's law is held: its command, gain and
                # reference state (as Solution.policy does)
                u = feedback_law(us[j][i], xs[j][i], feedback * Ls[j][i], x, data.u_min,
                                 data.u_max)
                xn = flow(x, u, 1.0)
                if g is None:       # time-based switching, possibly shifted
                    stop = k >= N + shifts[j]
                    done_now = jnp.zeros((), bool)
                else:               # state-triggered: the guard crosses zero upwards
                    hit = (k >= N // 2) & (g(x, params) < 0) & (g(xn, params) >= 0)
                    stop = jnp.zeros((), bool)
                    done_now = hit
                active = ~done & ~stop
                first = active & done_now           # the step in which the guard fires
                x_pre = jnp.where(first, x, x_pre)
                u_pre = jnp.where(first, u, u_pre)
                x_new = jnp.where(active, xn, x)
                done = done | first
                n_done = n_done + active
                return (x_new, done, n_done, x_pre, u_pre), None

            m = problem.control_dim
            (x, hit, n, x_pre, u_pre), _ = jax.lax.scan(
                body, (x, jnp.zeros((), bool), jnp.zeros((), int), x, jnp.zeros(m)),
                jnp.arange(N + max_shift))
            if g is not None:
                # the crossing inside its step, by bisection on the fraction of the step
                # (re-integrated from its start with the same held command) to 2^-40 of a
                # control interval; linear interpolation of the state, used before, could put
                # the switch most of an interval off for a guard that jumps (the "closest
                # approach" grasp guard is -1 outside the hand's reach)
                def bisect(_, lohi):
                    lo, hi = lohi
                    mid = 0.5 * (lo + hi)
                    up = g(flow(x_pre, u_pre, mid), params) >= 0
                    return jnp.where(up, lo, mid), jnp.where(up, mid, hi)

                _, th = jax.lax.fori_loop(0, BISECTIONS, bisect, (jnp.asarray(0.0),
                                                                    jnp.asarray(1.0)))
                x = jnp.where(hit, flow(x_pre, u_pre, th), x)
            return x, (x, n, hit)

        ends, steps, hits = zip(*through_phases(models, initial_state(problem, d), run_phase))
        return jnp.stack(ends), jnp.stack(steps), jnp.stack(hits)

    return jax.vmap(one)(params_b, shifts_b)


def perturbed_rollouts(problem: HybridProblem, sol: Solution, params_batch, *,
                       feedback: bool, shifts=None, substeps: int = 2, guards=None,
                       max_extra: int = 0, return_events: bool = False):
    """States at the end of every phase (before its reset) for a batch of models.

    Args:
        params_batch: the problem's parameter pytree with a leading batch axis ``B`` on
            every leaf (see :func:`sample_parameters`).
        feedback: apply the feedback law (``True``) or the open-loop commands.
        shifts: optional ``(B, K+1)`` integers, control steps by which each phase's end is
            delayed (> 0) or advanced (< 0); time-based switching only.
        substeps: RK4 sub-steps per control interval.
        guards: optional per-phase ``g(x, params) -> ()`` (hashable callables): switch
            state-triggered instead, when ``g`` crosses zero upwards (no earlier than half
            the planned phase; the crossing is located inside its step by bisection),
            or after ``N_j + max_extra`` steps if it never does (``return_events`` says
            which). Upwards only: a guard of :class:`~stiffopt.simulate.EventPhase` with
            ``direction=-1`` is passed here negated, as a function defined once (e.g. at
            module level: a new lambda at every call would compile the rollouts again).
        max_extra: steps a state-triggered phase may run past its plan.
        return_events: also return the ``(B, K+1)`` number of steps each phase ran and
            whether its guard fired (always ``False`` for time-based switching).

    Returns:
        ``(B, K+1, n)`` end-of-phase states; with ``return_events`` the tuple
        ``(states, steps, fired)``.
    """
    leaves = jax.tree_util.tree_leaves(params_batch)
    if not leaves:
        raise ValueError("params_batch: expected a pytree with array leaves, received none")
    sizes = {np.shape(a)[0] if np.ndim(a) else None for a in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"params_batch: expected every leaf with one leading batch axis of "
                         f"the same size (stiffopt.hybrid.batch_data's), received leading "
                         f"sizes {sorted(sizes, key=str)}")
    B = int(np.shape(leaves[0])[0])
    K1 = problem.num_phases
    if not isinstance(feedback, (bool, np.bool_)):
        # "no" applied the feedback law
        raise ValueError(f"feedback: expected True or False, received {feedback!r}")
    if shifts is None:
        shifts = np.zeros((B, K1), dtype=int)
    else:   # 0.6 was read as 0: integers only, never truncated
        raw = np.asarray(shifts)
        if raw.dtype == bool or not (np.issubdtype(raw.dtype, np.number) and np.all(
                np.isfinite(raw)) and np.all(raw == np.round(raw))):
            raise ValueError(f"shifts: expected integers (control steps), received "
                             f"{raw.ravel()[:6].tolist()}")
        shifts = raw.astype(int)
    if shifts.shape != (B, K1):
        raise ValueError(f"shifts: expected shape ({B}, {K1}), received {shifts.shape}")
    if np.any(shifts < -np.asarray(problem.num_steps) + 1):
        raise ValueError("shifts: a phase cannot be cut by all of its steps")
    if not is_integer(substeps, 1):     # 1.7 ran 1
        raise ValueError(f"substeps: expected an integer >= 1, received {substeps!r}")
    if isinstance(max_extra, bool) or not isinstance(max_extra, (int, np.integer)) or \
            max_extra < 0:
        raise ValueError(f"max_extra: expected an integer >= 0, received {max_extra!r}")
    check_grid(sol, problem)
    if guards is not None:
        guards = tuple(guards)
        if len(guards) != K1:
            raise ValueError(f"guards: expected one per phase ({K1}), received {len(guards)}")
        if np.any(shifts != 0):
            raise ValueError("shifts: only for time-based switching (guards=None)")
    max_shift = int(max(0, shifts.max())) if guards is None else int(max_extra)
    data = problem.data(durations=sol.durations)
    plan = (tuple(jnp.asarray(u) for u in sol.u), tuple(jnp.asarray(x) for x in sol.x),
            tuple(jnp.asarray(L) for L in sol.gains))
    out = _rollouts(problem, max_shift, int(substeps), guards, data, plan, params_batch,
                    jnp.asarray(shifts), jnp.asarray(1.0 if feedback else 0.0))
    out = tuple(np.asarray(o) for o in out)
    if guards is not None and not return_events and not np.all(out[2]):
        # those samples' "end of phase" is the state after N_j + max_extra steps: say so
        missed = {j: int(np.sum(~out[2][:, j])) for j in range(K1) if not np.all(out[2][:, j])}
        warnings.warn("perturbed_rollouts: the guard never fired for "
                      + ", ".join(f"{c} of {B} samples in phase {j}" for j, c in missed.items())
                      + f": their end states are those after N_j + max_extra ({max_extra}) "
                      f"steps, not switches (return_events=True says which)", stacklevel=2)
    return out if return_events else out[0]


def sample_parameters(params, spread: dict, size: int, seed: int = 0):
    """``size`` copies of ``params`` with named leaves scaled by ``U(1 - s, 1 + s)``.

    Args:
        params: a pytree of NamedTuples / dicts (e.g. ``{"robot": BrachiatorParams(), ...}``).
        spread: ``{"robot.m1": 0.1, "act.kappa": 0.1, ...}``, dotted paths to leaves and their
            relative half-widths.

    Returns:
        ``(batch, factors)``: the batched pytree and ``{path: (size,) factor}``.
    """
    bad = {k: s for k, s in spread.items()
           if isinstance(s, bool) or not np.isfinite(s) or not 0 <= s < 1}
    if bad:
        raise ValueError(f"spread: expected relative half-widths in [0, 1) (a parameter "
                         f"scaled by U(1 - s, 1 + s) must stay positive), received {bad}")
    rng = np.random.default_rng(seed)
    factors = {k: rng.uniform(1 - s, 1 + s, size) for k, s in spread.items()}

    def path_of(kp):
        return ".".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k))))
                        for k in kp)

    found = set()

    def leaf(kp, v):
        p = path_of(kp)
        a = np.broadcast_to(np.asarray(v, dtype=float), (size,) + np.shape(v))
        if p in factors:
            found.add(p)
            a = a * factors[p].reshape((size,) + (1,) * np.ndim(v))
        return jnp.asarray(a)

    batch = jax.tree_util.tree_map_with_path(leaf, params)
    missing = sorted(set(spread) - found)
    if missing:
        raise ValueError(f"spread: no parameter named {missing}")
    return batch, factors


def success_rate(errors: np.ndarray, tol: float) -> float:
    """Fraction of samples whose every error is ``<= tol`` (NaN counts as failure).

    Args:
        errors: ``(S,)`` one error per sample, or ``(S, E)`` several per sample (all must
            be within ``tol``).
        tol: a finite tolerance >= 0.
    """
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol: expected a finite number >= 0, received {tol!r}")
    e = np.asarray(errors, dtype=float)
    if e.ndim not in (1, 2) or e.shape[0] == 0:
        raise ValueError(f"errors: expected (samples,) or (samples, errors) with at least "
                         f"one sample, received shape {e.shape}")
    ok = np.where(np.isnan(e), False, e <= tol)     # a NaN error is a failure
    return float(np.mean(ok if e.ndim == 1 else np.all(ok, axis=1)))


def success_interval(rate: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success ``rate`` measured on ``n`` samples (SciPy's
    ``binomtest``): at 100 samples a measured 80 % is 71-87 %, so rates of one study differ
    by chance by more than a few points."""
    from scipy.stats import binomtest
    if n < 1:
        raise ValueError(f"success_interval: n = {n}, expected at least one sample")
    k = round(rate * n)
    if abs(k - rate * n) > 1e-6 * n:
        raise ValueError(f"success_interval: rate {rate} is not a count out of {n}")
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


__all__: Sequence[str] = ("perturbed_rollouts", "sample_parameters", "success_rate",
                          "success_interval")
