"""The ``stiffopt`` command: reproduce the paper, solve a task, export, simulate, bench.

Bad input (unknown key, wrong type, non-physical value, missing or corrupt results folder,
an output folder that cannot be written) prints one line ``stiffopt: error: ...`` and exits
with status 2, without a traceback; the output folder is checked before any solve. Only
:class:`stiffopt.errors.InputError` (and its subclass ``ConfigError``) counts as bad input:
any other exception is a fault of the program, which exits with status 1, a short message
and the traceback written to ``stiffopt-error.log`` in the output folder (path printed).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import traceback
from pathlib import Path

import numpy as np

from .checks import not_allowed
from .errors import InputError
from .status import Status


def _add_verbosity(p):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--verbose", action="store_true", help="print iteration tables")
    g.add_argument("--quiet", action="store_true", help="print nothing but errors")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="stiffopt", description=(
        "Spatio-temporal optimal control of hybrid robots with variable stiffness "
        "(Nakanishi et al., Autonomous Robots 2017)."))
    sub = ap.add_subparsers(dest="command", required=True)

    rp = sub.add_parser("reproduce", help="run a paper experiment and write results/figures")
    rp.add_argument("experiment", choices=["swing", "stiffness", "range", "multiswing", "hopping",
                                           "calibrate", "robustness", "design", "all"])
    rp.add_argument("--out", required=True, help="output directory")
    rp.add_argument("--quick", action="store_true", help="coarse settings (for tests)")
    rp.add_argument("--reanalyze", action="store_true",
                    help="multiswing: no optimization, re-run the simulations and the mismatch "
                         "study on the solutions saved in --out")
    rp.add_argument("--workers", type=int, default=None,
                    help="design: Dask worker processes of its sweeps (0: in this process; "
                         "default one per core)")
    _add_verbosity(rp)

    sp = sub.add_parser("solve", help="solve a brachiation task from flags or a TOML file")
    sp.add_argument("kind", nargs="?", choices=["brachiation"], default=None)
    sp.add_argument("--config", help="TOML task file (every key: docs/howto/task-files.md, "
                    "or python -c \"import stiffopt.config as c; print(c.reference())\")")
    sp.add_argument("--d-start", type=float)
    sp.add_argument("--d-target", type=float)
    sp.add_argument("--T", type=float, help="nominal (or fixed) duration [s]")
    sp.add_argument("--N", type=int, help="number of time steps")
    sp.add_argument("--integrator", choices=["euler", "rk4"])
    sp.add_argument("--fixed-stiffness", action="store_true")
    sp.add_argument("--no-temporal", action="store_true", help="keep the duration fixed")
    sp.add_argument("--out", required=True)
    _add_verbosity(sp)

    ep = sub.add_parser("export", help="write open-loop commands (and gains) at a control rate")
    ep.add_argument("dir")
    ep.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]")
    ep.add_argument("--format", choices=["csv"], default="csv")
    ep.add_argument("--gains", action="store_true", help="also write the feedback gains")
    ep.add_argument("--output", help="file to write (default DIR/commands_<rate>Hz.csv)")
    ep.add_argument("--name", default="solution",
                    help="the saved solution's name: DIR/NAME.npz and DIR/NAME.json (as "
                         "stiffopt.save_solution(DIR, sol, name=NAME) wrote them)")

    mp = sub.add_parser("simulate", help="re-run a saved controller on the continuous model")
    mp.add_argument("dir")
    mp.add_argument("--feedback", action="store_true", help="use the feedback law")
    mp.add_argument("--event-based", action="store_true",
                    help="state-triggered: the swing ends when the gripper comes within "
                         "--grasp-radius of the bar (not at the planned time)")
    mp.add_argument("--grasp-radius", type=float, default=None,
                    help="[m], with --event-based (default 0.01)")
    mp.add_argument("--mpc", action="store_true",
                    help="run under the receding-horizon controller (stiffopt.mpc): re-plans "
                         "every 0.1 s, the hand closes at the closest approach within 1 cm")
    mp.add_argument("--push", action="append", default=[], metavar="T0:DUR:INDEX:VALUE",
                    help="add VALUE to d(x[INDEX])/dt for t in [T0, T0+DUR] (repeatable)")
    mp.add_argument("--out", help="folder for the results (default: DIR)")
    mp.add_argument("--name", default="solution",
                    help="the saved solution's name (DIR/NAME.npz, DIR/NAME.json)")
    _add_verbosity(mp)

    wp = sub.add_parser("sweep", help="solve a grid or zip of tasks (TOML) on Dask, into a "
                                      "results table (see stiffopt.sweep)")
    wp.add_argument("tasks", help="TASKS.toml: task tables + a [sweep] table")
    wp.add_argument("--out", required=True, help="result directory (re-run to resume)")
    g = wp.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local worker processes (default: one per "
                                               "core; 0: in this process, no Dask)")
    g.add_argument("--scheduler", help="address of a running Dask scheduler (tcp://host:8786)")
    wp.add_argument("--chunk", type=int, help="tasks per Dask task (default: automatic)")
    wp.add_argument("--replay", action="store_true",
                    help="also replay each solution on the continuous model")
    wp.add_argument("--retry-failed", action="store_true", help="solve the ERROR rows again")
    wp.add_argument("--quiet", action="store_true", help="no progress bar")

    bp = sub.add_parser("bench", help="run the benchmark suite (benchmarks/run.py of a source "
                                      "checkout)")
    bp.add_argument("--quick", action="store_true")
    bp.add_argument("--out", default="bench")
    bp.add_argument("--repo", help="stiffopt source checkout holding benchmarks/ (default: the "
                                   "current folder or one above it)")
    bp.add_argument("--update-docs", action="store_true",
                    help="also refresh the committed benchmarks/RESULTS.md")

    bp.add_argument("--suite", action="store_true",
                    help="run the suite beyond the paper (benchmarks/suite/run.py) instead")
    bp.add_argument("--trajax-src", default=None,
                    help="with --suite: trajax source tree or git repository")
    bp.add_argument("--update-results", action="store_true",
                    help="with --suite: replace the suite section of benchmarks/RESULTS.md")

    dp = sub.add_parser("docs", help="build the documentation site to static HTML (mkdocs)")
    dp.add_argument("--out", default="site", help="output directory (default: site)")
    return ap


INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT, the shells' convention; it was 2, the status of a
bad input)."""


def _fail(msg):
    print(f"stiffopt: error: {msg}", file=sys.stderr)
    return 2


def _cmd_reproduce(a):
    from .report import reproduce
    reproduce(a.experiment, a.out, quick=a.quick, verbose=a.verbose,
              echo=(lambda *x: None) if a.quiet else print, reanalyze=a.reanalyze,
              workers=a.workers)
    return 0


def _solve_config(a) -> dict:
    from .config import load_toml, validate
    cfg = load_toml(a.config) if a.config else {}
    flags = {"d_start": a.d_start, "d_target": a.d_target, "T": a.T, "N": a.N,
             "integrator": a.integrator}
    task = dict(cfg.get("task", {}))
    task.update({k: v for k, v in flags.items() if v is not None})
    if a.fixed_stiffness:
        task["fixed_stiffness"] = True
    cfg["task"] = task
    if a.no_temporal:
        cfg.setdefault("temporal", {})["optimize"] = False
    return validate(cfg)


def _cmd_solve(a):
    from .config import build, write_task
    from .problems import brachiation as bx
    from .io import check_writable, save_solution, write_json
    from .simulate import replay
    from .solver import solve
    from .temporal import solve_spatiotemporal
    if a.kind is None and not a.config:
        raise InputError("solve: give a task kind ('brachiation') or --config FILE")
    cfg = _solve_config(a)
    out = check_writable(a.out)
    prob, temporal, u0 = build(cfg)
    options = bx.SOLVER_OPTIONS._replace(**cfg.get("solver", {}))   # as a sweep's task
    if temporal is None:
        sol = solve(prob, u0, options=options, verbose=a.verbose)
    else:
        sol = solve_spatiotemporal(prob, u0, temporal=temporal, options=options,
                                   verbose=a.verbose)
    save_solution(out, sol)
    write_task(out / "task.toml", cfg)
    rep = replay(prob, sol)
    res = {"J": sol.cost, "T_f": sol.final_time, "status": sol.status.name,
           "final_error_m": bx.gripper_error(sol.x[-1][-1], prob),
           "replay_error_m": bx.gripper_error(rep.x[-1][-1], prob), "config": cfg}
    write_json(out / "results.json", res)
    if not a.quiet:
        print(sol)
        print(f"final gripper error {res['final_error_m']:.4f} m (replayed "
              f"{res['replay_error_m']:.4f} m); results in {out}")
    return 0


MAX_EXPORT_ROWS = 1e7
"""The most rows ``stiffopt export`` writes (at 20 columns some 2 GB of CSV): a rate of 1e9 Hz
on a 0.8 s swing asked for 8e8 rows and ran out of time and memory before writing any."""


def _cmd_export(a):
    from .export import export_csv
    from .io import load
    from .io import check_writable
    if a.rate <= 0 or not np.isfinite(a.rate):
        raise not_allowed("--rate", a.rate, "a rate > 0 Hz", InputError)
    sol = load(a.dir, name=a.name)
    if sol.status == Status.NON_FINITE:
        raise InputError(f"{a.dir}: a NON_FINITE solution has no commands to export "
                         f"({sol.message})")
    path = Path(a.output) if a.output else Path(a.dir) / f"commands_{a.rate:g}Hz.csv"
    if path.is_dir():
        raise InputError(f"--output: {str(path)!r} is not allowed: it is a folder; expected "
                         f"the path of the CSV file to write")
    check_writable(path.parent, "--output" if a.output else "DIR")
    rows = a.rate * sol.final_time
    if rows > MAX_EXPORT_ROWS:
        raise not_allowed("--rate", a.rate, f"a rate giving at most {MAX_EXPORT_ROWS:.0e} rows "
                          f"(this {sol.final_time:.4g} s movement at {a.rate:g} Hz would be "
                          f"{rows:.3g} rows)", InputError)
    # a folder of 'stiffopt solve' / 'reproduce swing' holds a brachiation task: its
    # controls are the servos' angles; otherwise the units are not known here
    task = Path(a.dir) / "task.toml"
    units = ["rad"] * len(sol.u[0][0]) if task.is_file() else None
    export_csv(sol, path, a.rate, gains=a.gains, units=units)
    print(f"wrote {path}")
    return 0


SWEEP_FAILED = 3
"""Exit status of ``stiffopt sweep`` where some of its tasks raised (rows ``ERROR``; the
other rows are written)."""


def _cmd_sweep(a):
    from .sweep import run
    res = run(a.tasks, a.out, workers=a.workers, scheduler=a.scheduler, chunk=a.chunk,
              replay=a.replay, retry_failed=a.retry_failed, progress=not a.quiet,
              echo=(lambda *x: None) if a.quiet else print)
    if res["failed"]:
        print(f"sweep: {res['failed']} of {res['failed'] + res['solved']} tasks failed "
              f"(status ERROR, the message in their rows of {res['out']}/results.csv); "
              f"exit status {SWEEP_FAILED}", file=sys.stderr)
        return SWEEP_FAILED
    return 0


def find_repo(start=None) -> Path:
    """The stiffopt source checkout at or above ``start`` (default: the current folder):
    the first folder holding ``benchmarks/run.py`` beside a ``pyproject.toml`` of stiffopt.

    Raises:
        InputError: when there is none.
    """
    here = Path(start or Path.cwd()).resolve()
    for d in (here, *here.parents):
        proj = d / "pyproject.toml"
        if (d / "benchmarks" / "run.py").is_file() and proj.is_file() and \
                'name = "stiffopt"' in proj.read_text(errors="replace"):
            return d
    raise InputError(f"bench: no stiffopt source checkout at or above {str(here)!r} (expected "
                     f"benchmarks/run.py beside stiffopt's pyproject.toml): run it in a clone "
                     f"of the repository or pass --repo DIR")


def _cmd_bench(a):
    import runpy

    from .io import check_writable
    if a.repo is not None:
        repo = Path(a.repo)
        if not (repo / "benchmarks" / "run.py").is_file():
            raise InputError(f"--repo: {str(repo)!r} is not allowed: expected a stiffopt "
                             f"checkout holding benchmarks/run.py")
    else:
        repo = find_repo()
    check_writable(a.out)
    script = repo / "benchmarks" / ("suite/run.py" if a.suite else "run.py")
    argv = sys.argv
    sys.argv = [str(script)] + (["--quick"] if a.quick else []) + ["--out", a.out]
    if a.suite:
        sys.argv += (["--trajax-src", a.trajax_src] if a.trajax_src else []) + \
            (["--update-results"] if a.update_results or a.update_docs else [])
    elif a.update_docs:
        sys.argv += ["--update-docs"]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    return 0


def _cmd_docs(a):
    """``mkdocs build --strict`` of the source tree's mkdocs.yml into ``--out``."""
    import importlib.util
    import os
    import subprocess
    root = Path(__file__).resolve().parent.parent
    if not (root / "mkdocs.yml").exists():
        raise InputError(f"{root / 'mkdocs.yml'}: the documentation ships with the "
                                f"source tree (build it from a clone)")
    for mod in ("mkdocs", "material", "mkdocstrings_handlers.python"):
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            raise InputError(f"docs: the package {mod.split('.')[0]} is not installed: run "
                             f"pip install \".[docs]\"")
    out = Path(a.out).resolve()
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--clean",
                        "--config-file", str(root / "mkdocs.yml"), "--site-dir", str(out)],
                       cwd=root, capture_output=True, text=True,
                       env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    if r.returncode != 0:
        lines = [ln for ln in (r.stdout + r.stderr).splitlines()
                 if "WARNING" in ln or "ERROR" in ln or "Error" in ln]
        raise InputError(f"docs: mkdocs build --strict failed: "
                         f"{(lines or ['exit status ' + str(r.returncode)])[0].strip()}")
    print(f"wrote {out / 'index.html'}")
    return 0


def _cmd_simulate(a):
    from .cli_simulate import cmd_simulate
    return cmd_simulate(a)


COMMANDS = {"reproduce": _cmd_reproduce, "solve": _cmd_solve, "export": _cmd_export,
            "simulate": _cmd_simulate, "sweep": _cmd_sweep, "bench": _cmd_bench,
            "docs": _cmd_docs}


def _internal_error(a, exc) -> int:
    """Exit status 1: a short message, the traceback in a log file (path printed)."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    log = None
    for folder in (getattr(a, "out", None), getattr(a, "dir", None), tempfile.gettempdir()):
        if folder is None:
            continue
        try:
            from .io import atomic_write
            log = atomic_write(Path(folder) / "stiffopt-error.log", text)
            break
        except Exception:  # noqa: BLE001  (try the next folder)
            continue
    where = f"traceback in {log}" if log else "no folder could take the traceback"
    msg = " ".join(str(exc).split())[:200]
    print(f"stiffopt: internal error: {type(exc).__name__}: {msg} ({where}; this is a fault of "
          f"stiffopt, not of the input: please report it)", file=sys.stderr)
    return 1


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    from .driver import progress_bars
    bars = not getattr(a, "quiet", False) and not getattr(a, "verbose", False)
    try:
        with progress_bars(bars):
            return COMMANDS[a.command](a)
    except InputError as exc:
        return _fail(" ".join(str(exc).split()))
    except KeyboardInterrupt:
        print("stiffopt: interrupted", file=sys.stderr)
        return INTERRUPTED
    except Exception as exc:  # noqa: BLE001  (a fault: exit 1 with the traceback logged)
        return _internal_error(a, exc)


if __name__ == "__main__":
    sys.exit(main())
