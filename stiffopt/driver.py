"""The one Python loop around a compiled solver: step, fetch, callbacks, Ctrl-C.

:func:`drive` runs ``state = init(start)`` then ``state = step(state)`` until
``state.status`` is final, with one device-to-host transfer per iteration (the row that
``summary`` makes of the state). After each iteration every callback gets ``(state, row)``;
Ctrl-C ends the loop with :attr:`~stiffopt.Status.INTERRUPTED` and the last state. The
fixed-time solve (:func:`stiffopt.solve`), Algorithm 1's outer loop
(:func:`stiffopt.solve_spatiotemporal`) and the sequential solve run through it; the final
feedback gains are then computed by the solver's ``finish`` (one compiled step that, on a
finished state, only recomputes the gains at its trajectory).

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
    """Called with ``(state, row)`` after every iteration (``first`` after ``init``)."""

    def first(self, state, row: dict):
        self(state, row)

    def __call__(self, state, row: dict):
        pass

    def close(self):
        pass


class History(Callback, list):
    """The host rows of every iteration, the first one included (``Solution.history``)."""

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


def _host_row(summary, state):
    row, code = jax.device_get((summary(state), state.status))
    return {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in row.items()}, int(code)


def drive(init: Callable, step: Callable, start, callbacks: Sequence[Callback] = (),
          summary: Callable = lambda s: {}):
    """Run a solver from Python: ``init(start)``, then ``step`` until the status is final.

    Args:
        init: ``init(start) -> state`` (compiled); ``state.status`` is ``RUNNING`` (-1)
            while iterating, else a :class:`~stiffopt.Status`.
        step: ``step(state) -> state`` (compiled).
        start: the argument of ``init``.
        callbacks: :class:`Callback` objects, called after every iteration; closed at the end.
        summary: ``summary(state) -> dict`` of arrays fetched once per iteration (the row
            the callbacks get, with plain Python numbers and lists).

    Returns:
        ``(state, status)``: the last state and its final :class:`~stiffopt.Status`
        (``INTERRUPTED`` on Ctrl-C, with the state of the last finished iteration).
    """
    try:
        state = init(start)
        row, code = _host_row(summary, state)
        for cb in callbacks:
            cb.first(state, row)
        status = None if code == RUNNING else Status(code)
        try:
            while status is None:
                state = step(state)
                row, code = _host_row(summary, state)
                for cb in callbacks:
                    cb(state, row)
                if code != RUNNING:
                    status = Status(code)
        except KeyboardInterrupt:
            status = Status.INTERRUPTED
    finally:
        for cb in callbacks:
            cb.close()
    return state, status
