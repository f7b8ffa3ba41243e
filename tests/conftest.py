import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

import stiffopt  # noqa: E402,F401  (enables float64)
from stiffopt import sweep_tasks  # noqa: E402


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module. The full suite in one process
    segfaulted inside XLA's compiler near tests/test_suite.py on 2026-12-15 (five runs; with
    and without the persistent cache and the background compile thread; every module passes
    alone); the programs of a finished module are not needed by the next one. The in-process
    sweep's record of the structures it has compiled goes with them (its ``structure_task``
    counts the tasks served by this process's compiled programs)."""
    yield
    jax.clear_caches()
    sweep_tasks._STRUCTURES.clear()
