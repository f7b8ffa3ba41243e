"""The one Python loop around a compiled solver: step, fetch, callbacks, Ctrl-C.

:func:`drive` runs ``state = init(start)`` then ``state = step(state)`` until
``state.status`` is final, with one device-to-host transfer per compiled call (the rows that
``summary`` makes of the states). After each iteration every callback gets ``(state, row)``;
Ctrl-C ends the loop with :attr:`~stiffopt.Status.INTERRUPTED` and the last state. The
fixed-time solve (:func:`stiffopt.solve`), Algorithm 1's outer loop
(:func:`stiffopt.solve_spatiotemporal`), the joint temporal solve and the sequential solve
run through it; the final feedback gains are then computed by the solver's ``finish`` (one
compiled step that, on a finished state, only recomputes the gains at its trajectory).

The fixed-time and joint solves step in *chunks* (``drive(..., chunk=K)``,
:func:`chunk_loop`): up to K iLQR iterations per compiled call, their history rows
collected on the device and fetched together. On a 2-core CPU a call costs about 0.5 ms of
dispatch and transfer, as much as a small problem's whole iteration (the suite's unicycle:
16.0 against 8.8 ms for the same 12 iterations run in one compiled loop, session 31). A
callback that reads the state (``Callback.reads_state``: :class:`EachStep`, the verbose
table) keeps one iteration per call, so that it sees every iteration's state.

Callbacks (Crocoddyl's shape): :class:`History` (rows kept for ``Solution.history``),
:class:`IterationTable` (the fixed-width table printed by ``verbose=True``) and
:class:`ProgressBar` (tqdm). :func:`progress_bars` turns the bars on for a ``with`` block:
the command line does so unless ``--quiet``.
"""
from __future__ import annotations

import contextlib
import contextvars
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .status import RUNNING, Status

_BARS = contextvars.ContextVar("stiffopt_progress_bars", default=False)


@contextlib.contextmanager
def progress_bars(enabled: bool = True):
    """Show a progress bar in the solves of the ``with`` block (:func:`bars_enabled`)."""
    token = _BARS.set(bool(enabled))
    try:
        yield
    finally:
        _BARS.reset(token)


def bars_enabled() -> bool:
    """Whether the enclosing :func:`progress_bars` block asks for progress bars."""
    return _BARS.get()


class Callback:
    """Called with ``(state, row)`` after every iteration (``first`` after ``init``).

    ``reads_state``: whether the callback reads ``state`` (True unless a subclass says
    otherwise). A chunked :func:`drive` runs several iterations per compiled call only where
    no callback does: its callbacks get every iteration's row but the state at the end of
    the chunk."""

    reads_state = True

    def first(self, state, row: dict):
        self(state, row)

    def __call__(self, state, row: dict):
        pass

    def close(self):
        pass


class History(Callback, list):
    """The host rows of every iteration, the first one included (``Solution.history``)."""

    reads_state = False

    def __call__(self, state, row):
        self.append(row)


class IterationTable(Callback):
    """Print ``header`` once, then ``line(state, row)`` per iteration."""

    def __init__(self, header: str, line: Callable):
        self.line = line
        print(header)

    def __call__(self, state, row):
        print(self.line(state, row))


class ProgressBar(Callback):
    """A tqdm bar advanced by every iteration after the first; ``postfix(row)`` gives its
    ``key=value`` fields."""

    def __init__(self, total: int, desc: str, unit: str, postfix: Callable = None):
        from tqdm.auto import tqdm
        self.bar = tqdm(total=total, desc=desc, unit=unit, leave=False)
        self.postfix = postfix

    def first(self, state, row):
        pass

    def __call__(self, state, row):
        self.bar.update(1)
        if self.postfix is not None:
            self.bar.set_postfix(**self.postfix(row))

    def close(self):
        self.bar.close()


class EachStep(Callback):
    """A plain function ``fn(state)`` called after every iteration but the first."""

    def __init__(self, fn: Callable):
        self.fn = fn

    def first(self, state, row):
        pass

    def __call__(self, state, row):
        self.fn(state)


class PackedSummary:
    """A ``summary`` (state -> dict of arrays) whose row and the state's status are fetched
    as one float64 vector made by one compiled call: one device-to-host transfer per
    iteration instead of one per field (trajax's cart-pole, 200 short iterations: 158 against
    40 us per row, session 15). Values keep their dtypes (integers below 2**53 are exact in
    float64). Make one per module-level summary, not per solve: each instance compiles.

    A summary of more than the state, ``summary(state, static, dynamic)`` (``static``
    hashable, e.g. the outer variables' layout; ``dynamic`` arrays, e.g. the problem's
    numbers), is bound to one solve's arguments with :meth:`bind`: the same compiled
    program serves every solve (eager array operations per row cost the temporal solve of
    the suite's pendulum 2 ms per outer iteration, half its time: session 23)."""

    def __init__(self, summary: Callable, with_args: bool = False):
        self.summary = summary

        def pack(s, *a):
            return jnp.concatenate([jnp.ravel(v).astype(jnp.float64)
                                    for v in jax.tree_util.tree_leaves((summary(s, *a),
                                                                        s.status))])
        self._pack_fn = pack
        self._pack = jax.jit(pack, static_argnums=(1,) if with_args else ())
        self._layout_cache = {}

    def __call__(self, state, *args):
        return self.summary(state, *args)

    def bind(self, static, dynamic) -> "_BoundSummary":
        """This summary with its arguments after the state fixed (one solve's)."""
        return _BoundSummary(self, (static, dynamic))

    def _layout(self, state, args):
        """``(tree, [(shape, dtype)], keys)`` of the packed row of ``state`` (cached by the
        state's structure, shapes and dtypes, and the static argument)."""
        leaves, struct = jax.tree_util.tree_flatten((state, args[1:]))
        key = (struct, args[:1],
               tuple((np.shape(v), getattr(v, "dtype", type(v))) for v in leaves))
        if key not in self._layout_cache:
            order = []

            def traced(s, *d):
                row = self.summary(s, *args[:1], *d)
                order.extend(row)       # the summary's key order (pytrees sort dict keys)
                return row, s.status
            leaves, tree = jax.tree_util.tree_flatten(jax.eval_shape(traced, state, *args[1:]))
            self._layout_cache[key] = (tree, [(v.shape, v.dtype) for v in leaves], order)
        return self._layout_cache[key]

    @staticmethod
    def _unpack(flat, layout):
        tree, shapes, keys = layout
        out, i = [], 0
        for shape, dtype in shapes:
            size = int(np.prod(shape, dtype=int))
            out.append(flat[i:i + size].astype(dtype).reshape(shape).tolist())
            i += size
        row, code = jax.tree_util.tree_unflatten(tree, out)
        return {k: row[k] for k in keys}, int(code)

    def traced(self, state, *args):
        """The packed row of ``state`` as a traced float64 vector (inside compiled code:
        :func:`chunk_loop`)."""
        return self._pack_fn(state, *args)

    def host(self, state, *args):
        """``(row, status code)`` with plain Python numbers and lists."""
        layout = self._layout(state, args)
        return self._unpack(np.asarray(self._pack(state, *args)), layout)

    def host_rows(self, state, rows, count, *args):
        """The ``(row, status code)`` pairs of the first ``count`` rows of a chunk's packed
        ``rows`` (:func:`chunk_loop`), fetched in one transfer; ``state``: any state of
        the solve (for the layout)."""
        layout = self._layout(state, args)
        rows, count = jax.device_get((rows, count))
        return [self._unpack(r, layout) for r in np.asarray(rows)[:int(count)]]


class _BoundSummary:
    """A :class:`PackedSummary` with the arguments after the state fixed."""

    def __init__(self, packed: PackedSummary, args: tuple):
        self.packed, self.args = packed, args

    def __call__(self, state):
        return self.packed(state, *self.args)

    def host(self, state):
        return self.packed.host(state, *self.args)

    def host_rows(self, state, rows, count):
        return self.packed.host_rows(state, rows, count, *self.args)


def _host_row(summary, state):
    if isinstance(summary, (PackedSummary, _BoundSummary)):
        return summary.host(state)
    row, code = jax.device_get((summary(state), state.status))
    return {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in row.items()}, int(code)


def chunk_loop(step: Callable, pack: Callable, size: int, limit, state):
    """Up to ``limit`` (at most ``size``; traced, so both sizes share one program)
    iterations of the traced ``step`` in one ``lax.while_loop``, ending at a final status;
    row ``i`` of a ``(size, F)`` buffer holds ``pack`` (a float64 vector, e.g.
    :meth:`PackedSummary.traced`) of the state after iteration ``i`` (NaN beyond ``count``).
    On a state already final exactly one step runs: the fixed-time iLQR step then only
    recomputes the gains at its trajectory (the end of a solve, :func:`drive`'s
    lookahead). Returns ``(state, rows, count)``."""
    width = jax.eval_shape(pack, state).shape[0]

    def cond(c):
        s, i, _ = c
        return (i < limit) & ((s.status == RUNNING) | (i == 0))

    def body(c):
        s, i, rows = c
        s = step(s)
        return s, i + 1, rows.at[i].set(pack(s))

    state, count, rows = jax.lax.while_loop(
        cond, body, (state, jnp.asarray(0, jnp.int32), jnp.full((size, width), jnp.nan)))
    return state, rows, count


def drive(init: Callable, step: Callable, start, callbacks: Sequence[Callback] = (),
          summary: Callable = lambda s: {}, lookahead: bool = False, chunk: int = 0):
    """Run a solver from Python: ``init(start)``, then ``step`` until the status is final.

    Args:
        init: ``init(start) -> state`` (compiled); ``state.status`` is ``RUNNING`` (-1)
            while iterating, else a :class:`~stiffopt.Status`.
        step: ``step(state) -> state`` (compiled).
        start: the argument of ``init``.
        callbacks: :class:`Callback` objects, called after every iteration; closed at the end.
        summary: ``summary(state) -> dict`` of arrays, each iteration's row (the row the
            callbacks get, with plain Python numbers and lists), fetched once per
            compiled call.
        lookahead: dispatch ``step`` of each state before fetching that state's row, so
            that the next iteration computes while Python fetches, runs the callbacks and
            dispatches (JAX's asynchronous dispatch). For a ``step`` that is cheap or
            useful on a finished state (the fixed-time iLQR step: there it computes the
            final gains); the computed states are the same either way.
        chunk: ``0`` (default): ``step(state) -> state``, one iteration per call. Else
            ``step(state, limit) -> (state, rows, count)`` runs up to ``limit``
            iterations in one compiled call (:func:`chunk_loop` with ``size = chunk``),
            ``summary`` a :class:`PackedSummary` whose packed rows those are; ``limit`` is
            ``chunk``, or 1 where some callback reads the state (``reads_state``), so
            that each gets the state of its own iteration. The states, rows and callbacks'
            calls are the same either way; Ctrl-C takes effect between chunks.

    Returns:
        ``(state, status, ahead)``: the last state, its final :class:`~stiffopt.Status`
        (``INTERRUPTED`` on Ctrl-C, with the last state whose row was fetched: a Ctrl-C
        while waiting for a step returns the state before it, one in the callbacks that
        state, whose callbacks then ran in part) and,
        with ``lookahead``, ``step(state)`` of that last state (already dispatched; None
        without ``lookahead`` or after Ctrl-C; with ``chunk``, the state it returns).
    """
    callbacks = list(callbacks)
    bad = [type(cb).__name__ for cb in callbacks if not isinstance(cb, Callback)]
    if bad:
        raise TypeError(f"callbacks: expected stiffopt.driver.Callback objects (EachStep(fn) "
                        f"wraps a plain function), received {', '.join(bad)}")

    def dispatch(state):
        """``(step(state), interrupted)``, the step dispatched ahead (Ctrl-C during the
        dispatch is raised after this state's row and callbacks)."""
        try:
            return advance(state), False
        except KeyboardInterrupt:
            return None, True

    if chunk:
        limit = jnp.asarray(1 if any(cb.reads_state for cb in callbacks) else chunk, jnp.int32)
        advance = lambda s: step(s, limit)  # noqa: E731
        rows_of = lambda out: summary.host_rows(out[0], out[1], out[2])  # noqa: E731
        state_of = lambda out: out[0]  # noqa: E731
    else:
        advance = step
        rows_of = lambda s: [_host_row(summary, s)]  # noqa: E731
        state_of = lambda s: s  # noqa: E731

    ahead, stop = None, False
    with contextlib.ExitStack() as closing:     # every callback closed, even if one fails
        for cb in callbacks:
            closing.callback(cb.close)
        state = init(start)
        if lookahead:
            ahead, stop = dispatch(state)
        row, code = _host_row(summary, state)
        for cb in callbacks:
            cb.first(state, row)
        status = None if code == RUNNING else Status(code)
        done = state        # the last state whose row was fetched
        try:
            while status is None:
                if stop:
                    raise KeyboardInterrupt
                if lookahead:
                    out = ahead
                    ahead, stop = dispatch(state_of(out))
                else:
                    out = advance(state)
                rows = rows_of(out)
                state = done = state_of(out)
                for row, code in rows:
                    for cb in callbacks:
                        cb(state, row)
                    if code != RUNNING:
                        status = Status(code)
        except KeyboardInterrupt:
            state, status, ahead, stop = done, Status.INTERRUPTED, None, False
    if stop:        # Ctrl-C while dispatching the last step ahead: the caller gets it
        raise KeyboardInterrupt
    return state, status, (None if ahead is None else state_of(ahead))
