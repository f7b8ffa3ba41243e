"""Validated task configuration (TOML file or command-line flags) for ``stiffopt solve``.

Every value is checked on load against :data:`SCHEMA`: unknown keys, wrong types,
non-finite numbers and out-of-range or non-physical values raise :class:`ConfigError`
with a one-line message naming the key, the value and what is allowed (the shared
helpers :func:`stiffopt.checks.not_allowed` and :func:`~stiffopt.checks.invalid`).

Example ``task.toml``::

    [task]
    kind = "brachiation"
    d_start = 0.42
    d_target = 0.50
    [temporal]
    optimize = true
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from .checks import invalid, not_allowed
from .errors import InputError


class ConfigError(InputError):
    """A configuration value is not allowed (message names key, value, rule)."""


def refuse(key: str, value, expected: str) -> ConfigError:
    """The :class:`ConfigError` for ``value`` of ``key`` (to ``raise``)."""
    return not_allowed(key, value, expected, ConfigError)


def _num(lo=None, hi=None, lo_open=False, integer=False):
    return ("int" if integer else "float", lo, hi, lo_open)


SCHEMA = {
    "task": {"kind": ("choice", ("brachiation",)), "d_start": _num(0.0, 0.9, True),
             "d_target": _num(0.0, 0.9, True), "T": _num(0.0, 10.0, True),
             "N": _num(1, 100000, integer=True), "integrator": ("choice", ("euler", "rk4")),
             "fixed_stiffness": ("bool",), "u2": _num(0.0, math.pi / 2)},
    "robot": {"m1": _num(0.0, None, True), "m2": _num(0.0, None, True),
              "I1": _num(0.0, None, True), "I2": _num(0.0, None, True),
              "l1": _num(0.0, None, True), "l2": _num(0.0, None, True),
              "lc1": _num(0.0), "lc2": _num(0.0), "d1": _num(0.0), "d2": _num(0.0),
              "g": _num(0.0, None, True)},
    "actuator": {"kappa": _num(0.0, None, True), "B": _num(0.0, None, True),
                 "C": _num(0.0, None, True), "rd": _num(0.0, None, True),
                 "alpha1": _num(0.0, None, True), "alpha2": _num(0.0, None, True)},
    "cost": {"QT": ("list", 4, 0.0), "R1": ("list", 2, 0.0, True), "R2": _num(0.0)},
    "temporal": {"optimize": ("bool",), "method": ("choice", ("quasi-newton", "gradient")),
                 "max_outer": _num(1, 10000, integer=True), "trust_radius": _num(0.0, 5.0, True),
                 "learning_rate": _num(0.0, None, True), "tol": _num(0.0, None, True)},
    "solver": {"max_iter": _num(1, 100000, integer=True), "tol": _num(0.0, None, True)},
}


DESCRIPTIONS = {
    "task.kind": "the task's robot and movement (one kind so far)",
    "task.d_start": "distance of the bar the swing starts from [m]",
    "task.d_target": "distance of the bar to reach [m]",
    "task.T": "nominal (or, with temporal.optimize = false, fixed) duration [s]",
    "task.N": "time steps of the swing",
    "task.integrator": "discretization of the dynamics",
    "task.fixed_stiffness": "one constant stiffness command u2, optimized with the duration, "
                            "instead of a u2(t) control (the paper's Sect. 4.4)",
    "task.u2": "start value of that constant u2 [rad] (only with fixed_stiffness)",
    "robot.m1": "mass of link 1 [kg]", "robot.m2": "mass of link 2 [kg]",
    "robot.I1": "inertia of link 1 about its centre of mass [kg m^2]",
    "robot.I2": "inertia of link 2 about its centre of mass [kg m^2]",
    "robot.l1": "length of link 1 [m]", "robot.l2": "length of link 2 [m]",
    "robot.lc1": "joint to centre of mass of link 1 [m] (<= l1)",
    "robot.lc2": "joint to centre of mass of link 2 [m] (<= l2)",
    "robot.d1": "viscous friction of joint 1 [N m s/rad]",
    "robot.d2": "viscous friction of joint 2 [N m s/rad]",
    "robot.g": "gravity [m/s^2]",
    "actuator.kappa": "MACCEPA spring constant [N/m]", "actuator.B": "lever length [m]",
    "actuator.C": "pin displacement [m] (> B)", "actuator.rd": "drum radius [m]",
    "actuator.alpha1": "bandwidth of the position servo [1/s]",
    "actuator.alpha2": "bandwidth of the stiffness servo [1/s]",
    "cost.QT": "terminal weights of the gripper's position error (x, y) and velocity (x, y)",
    "cost.R1": "running weights of the two servo commands",
    "cost.R2": "running weight of the squared spring tension F^2 of the MACCEPA",
    "temporal.optimize": "optimize the duration (Algorithm 1); false keeps task.T",
    "temporal.method": "outer update rule",
    "temporal.max_outer": "outer iterations at most",
    "temporal.trust_radius": "largest outer step in log duration",
    "temporal.learning_rate": "step of the gradient rule (method = \"gradient\")",
    "temporal.tol": "outer tolerance (log duration)",
    "solver.max_iter": "iLQR iterations per inner solve at most",
    "solver.tol": "iLQR stationarity tolerance, relative to J",
}
"""What each :data:`SCHEMA` key means (the reference page docs/howto/task-files.md is
:func:`reference`'s output; a test keeps the two equal)."""


def _rule_text(rule) -> str:
    if rule[0] == "choice":
        return " or ".join(f'`"{c}"`' for c in rule[1])
    if rule[0] == "bool":
        return "`true` or `false`"
    if rule[0] == "list":
        return f"{rule[1]} numbers {'>' if len(rule) > 3 and rule[3] else '>='} {rule[2]:g}"
    kind, lo, hi, lo_open = rule
    parts = [] if lo is None else [f"{'>' if lo_open else '>='} {lo:g}"]
    parts += [] if hi is None else [f"<= {hi:g}"]
    return ("an integer" if kind == "int" else "a number") + (
        " " + ", ".join(parts) if parts else "")


def defaults() -> dict:
    """``{"section.key": value}``: what a task without that key uses (the paper's swing,
    Table 1's robot, the MACCEPA of Sect. 4.1, :data:`~stiffopt.problems.brachiation.
    SOLVER_OPTIONS`)."""
    from .problems import brachiation as bx
    from .models.brachiator import BrachiatorParams
    from .models.maccepa import MaccepaParams
    from .temporal import TemporalOptions
    prob = build({})[0]
    t = TemporalOptions()
    out = {"task.kind": "brachiation", "task.d_start": bx.D_START, "task.d_target": bx.D_TARGET,
           "task.T": bx.T_NOMINAL, "task.N": bx.N_STEPS, "task.integrator": bx.INTEGRATOR,
           "task.fixed_stiffness": False, "task.u2": 0.3,
           "temporal.optimize": True, "temporal.method": t.method,
           "temporal.max_outer": t.max_outer, "temporal.trust_radius": 0.05,
           "temporal.learning_rate": t.learning_rate, "temporal.tol": t.tol,
           "solver.max_iter": bx.SOLVER_OPTIONS.max_iter, "solver.tol": bx.SOLVER_OPTIONS.tol}
    out.update({f"robot.{k}": v for k, v in BrachiatorParams()._asdict().items()})
    out.update({f"actuator.{k}": v for k, v in MaccepaParams()._asdict().items()})
    out.update({f"cost.{k}": np.asarray(prob.params[k]).tolist() for k in ("QT", "R1", "R2")})
    return out


def reference() -> str:
    """The Markdown table of every task-file key: its section, name, allowed values,
    default and meaning (from :data:`SCHEMA`, :func:`defaults` and :data:`DESCRIPTIONS`)."""
    d = defaults()
    fmt = lambda v: (f"`{str(v).lower()}`" if isinstance(v, bool) else  # noqa: E731
                     f'`"{v}"`' if isinstance(v, str) else f"`{v:g}`" if isinstance(v, float)
                     else f"`{v}`")
    rows = ["| key | allowed | default | meaning |", "|---|---|---|---|"]
    for sec, table in SCHEMA.items():
        for k, rule in table.items():
            key = f"{sec}.{k}"
            rows.append(f"| `[{sec}] {k}` | {_rule_text(rule)} | {fmt(d[key])} | "
                        f"{DESCRIPTIONS[key]} |")
    return "\n".join(rows) + "\n"


def _check_number(key, v, kind, lo, hi, lo_open):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise refuse(key, v, "an integer" if kind == "int" else "a number")
    if kind == "int" and not isinstance(v, int):
        raise refuse(key, v, "an integer")
    if not math.isfinite(v):
        raise refuse(key, v, "a finite number")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise refuse(key, v, f"{'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise refuse(key, v, f"<= {hi}")
    return float(v) if kind == "float" else int(v)


def validate(cfg: dict) -> dict:
    """Check a nested config dict against :data:`SCHEMA`; returns a normalized copy."""
    if not isinstance(cfg, dict):
        raise invalid("config", "a table of sections", type(cfg).__name__, ConfigError)
    out = {}
    for sec, table in cfg.items():
        if sec not in SCHEMA:
            owners = [s for s, keys in SCHEMA.items() if sec in keys]
            if owners and not isinstance(table, dict):
                raise ConfigError(f"{sec}: a key outside any table; expected it in "
                                  f"[{owners[0]}] (a line '[{owners[0]}]' above it)")
            raise ConfigError(f"{sec}: unknown section; allowed: {', '.join(SCHEMA)}")
        if not isinstance(table, dict):
            raise refuse(sec, table, "a table")
        out[sec] = {}
        for k, v in table.items():
            key = f"{sec}.{k}"
            if k not in SCHEMA[sec]:
                raise ConfigError(f"{key}: unknown key; allowed: {', '.join(SCHEMA[sec])}")
            rule = SCHEMA[sec][k]
            if rule[0] == "choice":
                if v not in rule[1]:
                    raise refuse(key, v, f"one of {list(rule[1])}")
                out[sec][k] = v
            elif rule[0] == "bool":
                if not isinstance(v, bool):
                    raise refuse(key, v, "true or false")
                out[sec][k] = v
            elif rule[0] == "list":
                n, lo = rule[1], rule[2]
                strict = len(rule) > 3 and rule[3]
                if not isinstance(v, list) or len(v) != n:
                    raise refuse(key, v, f"a list of {n} numbers")
                out[sec][k] = [_check_number(f"{key}[{i}]", x, "float", lo, None, strict)
                               for i, x in enumerate(v)]
            else:
                out[sec][k] = _check_number(key, v, *rule)
    _check_physical(out)
    _check_used(out)
    return out


def _check_used(cfg):
    """Keys the built problem would ignore are refused, not dropped: ``task.u2`` (the fixed
    stiffness's start) without ``task.fixed_stiffness = true``, and ``temporal`` options
    with ``temporal.optimize = false``."""
    t, tc = cfg.get("task", {}), cfg.get("temporal", {})
    if "u2" in t and not t.get("fixed_stiffness", False):
        raise refuse("task.u2", t["u2"], "only with task.fixed_stiffness = true (the variable-"
                     "stiffness problem optimizes u2 as a control)")
    unused = sorted(k for k in tc if k != "optimize")
    if unused and not tc.get("optimize", True):
        raise refuse(f"temporal.{unused[0]}", tc[unused[0]], "only with temporal.optimize = "
                     "true (the durations are fixed)")


def _check_physical(cfg):
    r, a, t = cfg.get("robot", {}), cfg.get("actuator", {}), cfg.get("task", {})
    from .models.brachiator import BrachiatorParams
    from .models.maccepa import MaccepaParams
    rp = BrachiatorParams()._replace(**r)
    ap = MaccepaParams()._replace(**a)
    for i in (1, 2):
        lc, ln = getattr(rp, f"lc{i}"), getattr(rp, f"l{i}")
        if lc > ln:
            raise refuse(f"robot.lc{i}", lc, f"<= robot.l{i} = {ln}")
    if ap.C <= ap.B:
        raise refuse("actuator.C", ap.C, f"> actuator.B = {ap.B} (spring rest length C - B "
                     "must be positive)")
    for k in ("d_start", "d_target"):
        if k in t and t[k] >= rp.l1 + rp.l2:
            raise refuse(f"task.{k}", t[k], f"< l1 + l2 = {rp.l1 + rp.l2} (the bars must be "
                         "within reach)")
        if k in t and t[k] <= abs(rp.l1 - rp.l2):
            raise refuse(f"task.{k}", t[k], f"> |l1 - l2| = {abs(rp.l1 - rp.l2):g} (no hanging "
                         "posture reaches a bar this close)")


def read_toml(path, what: str = "config") -> dict:
    """The tables of TOML file ``path``, not yet validated; a missing file or bad TOML is a
    :class:`ConfigError` that starts with ``what``."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what}: file {str(p)!r} does not exist")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what}: {str(p)!r} is not valid TOML: {exc}") from None


def load_toml(path) -> dict:
    """Read and validate a TOML task file."""
    return validate(read_toml(path))


def write_task(path, cfg: dict):
    """Validate ``cfg`` and write it atomically as a TOML task file (read by
    :func:`load_toml`; ``stiffopt simulate DIR`` rebuilds the problem from it)."""
    import tomli_w

    from .io import atomic_write
    return atomic_write(path, tomli_w.dumps(validate(cfg)))


def build(cfg: dict):
    """``(problem, temporal_options_or_None, u_init)`` for a validated config."""
    from .problems import brachiation as bx
    from .models.brachiator import BrachiatorParams
    from .models.maccepa import MaccepaParams
    from .temporal import TemporalOptions
    t, c = cfg.get("task", {}), cfg.get("cost", {})
    robot = BrachiatorParams()._replace(**cfg.get("robot", {}))
    act = MaccepaParams()._replace(**cfg.get("actuator", {}))
    fixed = t.get("fixed_stiffness", False)
    prob = bx.swing_problem(d_start=t.get("d_start", bx.D_START),
                            d_target=t.get("d_target", bx.D_TARGET), T=t.get("T", bx.T_NOMINAL),
                            N=t.get("N", bx.N_STEPS), integrator=t.get("integrator", bx.INTEGRATOR),
                            fixed_stiffness=fixed, u2=t.get("u2", 0.3), robot=robot, act=act)
    params = dict(prob.params)
    for k, key in (("QT", "QT"), ("R1", "R1")):
        if k in c:
            params[key] = np.asarray(c[k])
    if "R2" in c:
        params["R2"] = np.asarray(c["R2"])
    prob = prob.replace(params=params)
    tc = cfg.get("temporal", {})
    temporal = None
    if tc.get("optimize", True):
        kw = {k: tc[k] for k in ("method", "max_outer", "trust_radius", "learning_rate", "tol")
              if k in tc}
        kw.setdefault("trust_radius", 0.05)
        if fixed:
            kw.update(free_params=("u2",), param_bounds={"u2": (0.0, math.pi / 2)})
        temporal = TemporalOptions(**kw)
    return prob, temporal, np.zeros(prob.control_dim)
