"""The result table of a sweep: ``DIR/results.parquet`` and ``DIR/results.csv`` (pyarrow).

One row per task, keyed by ``key`` (:func:`stiffopt.sweep.task_key`). Both files are
rewritten from the rows in memory, each through a temporary file renamed over the old one
(``os.replace`` is atomic), so that a crash or Ctrl-C leaves either the previous table or
the new one, never a partial file. List values (``durations``, ``QT``) are list columns in
the Parquet file and JSON text in the CSV. Missing values are nulls (an ``ERROR`` row has
no cost); non-finite costs of a diverged solve stay ``inf``/``NaN`` (a status, not a zero).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

PARQUET = "results.parquet"
CSV = "results.csv"


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.csv  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        from .config import ConfigError
        raise ConfigError("sweep: pyarrow is not installed (it writes the result table): "
                          "pip install 'stiffopt[dask]'") from None
    return pa


def read_rows(path) -> list:
    """Rows (dicts) of a results Parquet file, ``[]`` if there is none."""
    p = Path(path)
    if not p.exists():
        return []
    return _pa().parquet.read_table(p).to_pylist()


class ResultStore:
    """Rows of a sweep directory, kept in memory and written atomically.

    Args:
        out: the sweep directory (created on the first write).
        flush_seconds: :meth:`add` rewrites the files when this long has passed since the
            last write (:meth:`flush` always does).
    """

    def __init__(self, out, flush_seconds: float = 2.0):
        _pa()                                   # fail before any task runs, not at the first write
        self.out = Path(out)
        self.flush_seconds = flush_seconds
        self.rows = {r["key"]: r for r in read_rows(self.out / PARQUET)}
        self._last = time.monotonic()
        self._dirty = False

    def finished(self, retry_failed: bool = False) -> set:
        """Keys that need no solve (all rows; without the ``ERROR`` rows if ``retry_failed``)."""
        from .sweep_tasks import ERROR
        return {k for k, r in self.rows.items() if not (retry_failed and r.get("status") == ERROR)}

    def add(self, rows) -> None:
        for r in rows:
            self.rows[r["key"]] = r
        self._dirty = True
        if time.monotonic() - self._last >= self.flush_seconds:
            self.flush()

    def table(self):
        """The rows as a ``pyarrow.Table`` (columns in order of first appearance)."""
        pa = _pa()
        cols = {}
        for r in self.rows.values():
            for k in r:
                cols.setdefault(k, None)
        return pa.table({c: pa.array([r.get(c) for r in self.rows.values()]) for c in cols})

    def flush(self) -> None:
        """Write both files atomically (nothing to do if no row changed)."""
        if not self.rows or (not self._dirty and (self.out / PARQUET).exists()):
            return
        pa = _pa()
        self.out.mkdir(parents=True, exist_ok=True)
        t = self.table()
        _atomic(self.out / PARQUET, lambda p: pa.parquet.write_table(t, p))
        flat = pa.table({c: (pa.array([None if v is None else json.dumps(v)
                                       for v in t.column(c).to_pylist()], pa.string())
                             if pa.types.is_list(t.schema.field(c).type) else t.column(c))
                         for c in t.column_names})
        _atomic(self.out / CSV, lambda p: pa.csv.write_csv(flat, p))
        self._last = time.monotonic()
        self._dirty = False


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(str(tmp))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
