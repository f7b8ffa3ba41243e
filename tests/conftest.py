import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

# The pytest process compiles several hundred programs; with JAX's persistent compilation
# cache on, writing or reading one of them crashed that process four times on 2026-12-15
# (a segmentation fault inside jax's compilation_cache put_executable_and_time /
# get_executable_and_time, in test_status.py and test_suite.py, on a fresh clone with an
# empty cache and on a warm one; every test passes when run on its own). The tests run
# without it in this process; the subprocesses they start (the CLI, the examples) keep
# stiffopt's default cache. (Set before stiffopt is imported: its import computes module
# constants, and JAX decides whether to use the cache at its first compilation.)
jax.config.update("jax_enable_compilation_cache", False)

import stiffopt  # noqa: E402,F401  (enables float64)


import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module. The full suite in one process
    segfaulted inside XLA's compiler near tests/test_suite.py on 2026-12-15 (five runs; with
    and without the persistent cache and the background compile thread; every module passes
    alone); the programs of a finished module are not needed by the next one."""
    yield
    jax.clear_caches()
