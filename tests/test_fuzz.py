"""Fuzzing (issue 14): random hybrid problems and malformed inputs.

Every solve ends with a true status (finite results unless the status is NON_FINITE, which
says so; controls within their bounds; cost terms that add up) or with a one-line
``ValueError`` before tracing; every malformed command line, TOML file or saved file ends
with exit status 2 and one line, or a complete valid result; nothing is written half.

The ``slow`` run (``pytest -m slow tests/test_fuzz.py -s``) prints its figures; the CI
version runs a few examples of each kind.
"""
import collections
import json
import re

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import stiffopt as so
from stiffopt import cli, config, io
from stiffopt.errors import InputError

N_STEPS, OPTIONS = 8, so.ILQROptions(max_iter=25)


def _dyn(j):
    def f(x, u, p):
        lin = p["A"][j] @ x + p["B"][j] @ u * p["bscale"]
        nl = p["nl"] * jnp.sin(x) + p["cub"] * x ** 3 + p["logw"] * jnp.log(p["logc"] + x[1])
        return (lin + nl) * jnp.where(x[0] > p["limit"], jnp.nan, 1.0)
    return f


def _run(x, u, p):
    return p["R"] * u @ u + p["Q"] * x @ x


def _final(x, p):
    return p["Qf"] * jnp.sum((x - p["xf"]) ** 2)


def _reset(j):
    return lambda x, p: p["G"][j] @ x + p["g"][j]


def _via(j):
    return lambda x, p: p["Wv"][j] * jnp.sum((x - p["xv"][j]) ** 2)


def _tcost(T, p):
    return p["w"] * jnp.sum(T)


def structure(P, via):
    """One compiled structure: P phases of N_STEPS, n = 2, m = 1; all numbers traced."""
    trs = [so.Transition(_reset(j), _via(j) if via else None) for j in range(P - 1)]
    return so.HybridProblem([so.Phase(_dyn(j), _run, N_STEPS, 1.0) for j in range(P)], trs,
                            _final, 2, 1, x0=np.zeros(2), params=random_params(
                                np.random.default_rng(0), P, benign=True),
                            duration_cost=_tcost, integrator="rk4")


def _log_uniform(rng, lo, hi, size=None):
    return 10.0 ** rng.uniform(lo, hi, size)


def random_params(rng, P, benign=False):
    """Numbers of one problem: scales over many decades (ill-conditioned), singular resets,
    and (unless benign) NaN regions of the dynamics: x[0] > limit, or log of a negative."""
    k = max(P - 1, 1)
    p = {"A": rng.normal(size=(P, 2, 2)) * _log_uniform(rng, -2, 1),
         "B": rng.normal(size=(P, 2, 1)), "bscale": _log_uniform(rng, -6, 2),
         "nl": rng.normal() * (rng.random() < 0.5), "cub": rng.normal() * (rng.random() < 0.3),
         "logw": 0.0, "logc": 10.0, "limit": np.inf,
         "R": _log_uniform(rng, -8, 2), "Q": _log_uniform(rng, -8, 2) * (rng.random() < 0.7),
         "Qf": _log_uniform(rng, -2, 8), "xf": rng.normal(size=2) * 3,
         "G": np.eye(2) + rng.normal(size=(k, 2, 2)) * rng.choice([0.0, 0.3, 3.0]),
         "g": rng.normal(size=(k, 2)), "Wv": _log_uniform(rng, -2, 6, k) * (rng.random() < 0.8),
         "xv": rng.normal(size=(k, 2)), "w": _log_uniform(rng, -3, 1)}
    if rng.random() < 0.1:
        p["G"][0] = 0.0                                   # a reset that forgets the state
    if not benign and rng.random() < 0.25:
        p["limit"] = rng.uniform(-1.0, 3.0)               # NaN beyond it
    if not benign and rng.random() < 0.15:
        p["logw"], p["logc"] = rng.normal(), rng.uniform(-0.5, 2.0)
    return {k: jnp.asarray(v, dtype=float) for k, v in p.items()}


def random_case(rng, P):
    """(params, x0, durations, bounds, u_init, bad) with a few invalid inputs (``bad``)."""
    x0 = rng.normal(size=2) * _log_uniform(rng, -2, 1.5)
    durations = rng.uniform(0.05, 3.0, P)
    b = _log_uniform(rng, -2, 1) if rng.random() < 0.5 else None
    u0 = rng.normal(size=(P * N_STEPS, 1)) * _log_uniform(rng, -1, 1)
    bad = None
    r = rng.random()
    if r < 0.03:
        x0[rng.integers(2)], bad = rng.choice([np.nan, np.inf]), "x0"
    elif r < 0.06:
        durations[rng.integers(P)], bad = rng.choice([0.0, -1.0, np.nan]), "durations"
    elif r < 0.08:
        u0, bad = u0[:-1], "u_init"
    elif r < 0.10:
        u0[0, 0], bad = np.nan, "u_init"
    return random_params(rng, P), x0, durations, b, u0, bad


def check_solution(sol, bound):
    """The status is true: what it claims holds of the returned result."""
    assert isinstance(sol.status, so.Status) and sol.message and "\n" not in sol.message
    arrays = sol.x + sol.u + sol.gains
    if sol.status == so.Status.NON_FINITE:
        assert "finite" in sol.message.lower()
        return
    assert np.isfinite(sol.cost), (sol.status, sol.cost)
    assert all(np.all(np.isfinite(a)) for a in arrays), sol.status
    if bound is not None:
        assert all(np.all(np.abs(u) <= bound * (1 + 1e-12)) for u in sol.u)
    t = sol.cost_terms
    total = float(t["terminal"]) + float(np.sum(t["via"])) + float(np.sum(t["running"])) + \
        float(t.get("duration", 0.0))
    assert total == pytest.approx(sol.cost, rel=1e-9, abs=1e-9)
    h0 = sol.history[0]["cost"] if sol.history else np.inf
    if np.isfinite(h0):
        assert sol.cost <= h0 * (1 + 1e-9) + 1e-12      # never worse than the initial guess


def run_problem(base, rng, P, counts, tmp=None, temporal=False):
    params, x0, durations, b, u0, bad = random_case(rng, P)
    try:
        prob = base.replace(params=params, x0=x0, u_min=None if b is None else -b * np.ones(1),
                            u_max=None if b is None else b * np.ones(1))
        if temporal:
            sol = so.solve_spatiotemporal(prob, u0, options=OPTIONS, durations=durations,
                                          temporal=so.TemporalOptions(max_outer=3))
        else:
            sol = so.solve(prob, u0, options=OPTIONS, durations=durations)
    except ValueError as exc:
        msg = str(exc)
        assert bad is not None, f"unexpected ValueError: {msg}"
        assert "\n" not in msg and bad.split("_")[0] in msg, msg
        counts["one-line ValueError"] += 1
        return
    assert bad is None, f"invalid {bad} accepted"
    check_solution(sol, b)
    counts[sol.status.name] += 1
    if tmp is not None:                                   # saved and loaded back whole
        io.save_solution(tmp, sol)
        back = io.load(tmp)
        assert back.status == sol.status and len(back.x) == P
        assert not [f for f in tmp.iterdir() if f.name.startswith(".")]


def fuzz_problems(n, tmp_path, structures, temporal_every=0):
    counts, rng = collections.Counter(), np.random.default_rng(2026)
    for i in range(n):
        P, via = structures[i % len(structures)]
        base = _BASES.setdefault((P, via), structure(P, via))
        run_problem(base, rng, P, counts, tmp_path / f"s{i % 7}" if i % 10 == 0 else None,
                    temporal=bool(temporal_every) and P == 2 and i % temporal_every == 0)
    return counts


_BASES = {}
ALL_STRUCTURES = [(P, via) for P in (1, 2, 3) for via in (False, True) if P > 1 or not via]


def test_random_hybrid_problems_ci(tmp_path):
    counts = fuzz_problems(16, tmp_path, [(2, True)])
    assert sum(counts.values()) == 16


@pytest.mark.slow
def test_random_hybrid_problems_1000(tmp_path):
    counts = fuzz_problems(1000, tmp_path, ALL_STRUCTURES, temporal_every=10)
    print(f"\nfuzz: {sum(counts.values())} problems, outcomes {dict(counts)}")
    assert sum(counts.values()) == 1000


# ---------------------------------------------------------------- malformed inputs
VALID_TOML = "[task]\nd_start = 0.42\nd_target = 0.46\nN = 50\n[temporal]\noptimize = false\n"


def _mutate(text, rng):
    ops = [lambda s, i: s[:i] + s[i + 1:], lambda s, i: s[:i] + rng.choice(list("=[]\"'#.\n-e9x")) + s[i:],
           lambda s, i: s[:i] + s[i:].replace("0.4", rng.choice(["-0.4", "nan", "inf", "4e9", "'a'",
                                                                 "true", "[1]", "0"]), 1),
           lambda s, i: s[:i]]
    for _ in range(rng.integers(1, 4)):
        text = ops[rng.integers(len(ops))](text, int(rng.integers(len(text) + 1)))
    return text


def check_toml(text, tmp_path, counts):
    f = tmp_path / "task.toml"
    f.write_text(text)
    try:
        cfg = config.load_toml(f)
    except config.ConfigError as exc:
        assert "\n" not in str(exc).strip() and str(exc), str(exc)
        counts["TOML refused in one line"] += 1
        return
    assert config.validate(cfg) == cfg                      # what is accepted is valid
    counts["TOML valid"] += 1


def check_saved(tmp_path, which, content, counts, capsys):
    d = tmp_path / "saved"
    if not (d / "solution.npz").exists():
        from test_cli_errors import _fake_swing_solution
        io.save_solution(d, _fake_swing_solution())
        check_saved.good = {f: (d / f).read_bytes() for f in ("solution.npz", "solution.json")}
    for f, data in check_saved.good.items():
        (d / f).write_bytes(data)
    (d / which).write_bytes(content)
    for f in d.glob("commands_*"):
        f.unlink()
    rc = cli.main(["export", str(d), "--rate", "50"])
    err = capsys.readouterr().err
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        assert err.startswith("stiffopt: error: ") and err.count("\n") == 1, err
        assert str(d / which) in err or str(d) in err, err
        counts["saved file refused in one line"] += 1
    else:
        np.loadtxt(d / "commands_50Hz.csv", delimiter=",")  # written whole
        counts["saved file still valid"] += 1
    assert not [f for f in d.iterdir() if f.name.startswith(".")]


BAD_ARGV = [
    ["solve", "brachiation", "--N", "x", "--out", "o"], ["solve", "--T", "1e400", "--out", "o"],
    ["export", "{d}", "--rate", "-5"], ["export", "{d}", "--rate", "nan"],
    ["export", "{d}", "--rate", "inf"], ["export", "{d}", "--output", "{f}/x.csv"],
    ["simulate", "{d}", "--push", "a:b:c:d"], ["simulate", "{d}", "--push", "0:1:99:1"],
    ["simulate", "{d}", "--grasp-radius", "-1", "--event-based"],
    ["simulate", "{d}", "--grasp-radius", "0.02"], ["simulate", "{d}", "--mpc", "--event-based"],
    ["simulate", "{d}", "--mpc", "--feedback"], ["simulate", "{d}", "--push", "0:-1:0:1"],
    ["reproduce", "swing", "--out", "{f}/sub"], ["reproduce", "range", "--reanalyze",
                                                 "--out", "{d}"],
    ["reproduce", "multiswing", "--reanalyze", "--out", "{d}"],
    ["bench", "--repo", "{d}"], ["solve", "brachiation", "--out", "{f}"],
    ["solve", "--config", "{d}/missing.toml", "--out", "o"], ["nonsense"], [],
]


def check_argv(argv, tmp_path, counts, capsys):
    d, f = tmp_path / "saved", tmp_path / "a_file"
    f.write_text("x")
    argv = [a.format(d=d, f=f) for a in argv]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:                               # argparse: usage + one line
        rc = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, (argv, rc, err)
    assert err and re.match(r"(stiffopt: error: |usage: |stiffopt [a-z]+: error: )", err[0]
                            if err[0].startswith("stiffopt") else err[-1]), err
    assert "Traceback" not in "\n".join(err)
    counts["command line refused"] += 1


def fuzz_inputs(n_toml, n_bytes, tmp_path, capsys):
    counts, rng = collections.Counter(), np.random.default_rng(7)
    for _ in range(n_toml):
        check_toml(_mutate(VALID_TOML, rng), tmp_path, counts)
    good = {}
    for i in range(n_bytes):
        which = ("solution.npz", "solution.json")[i % 2]
        if not good:
            check_saved(tmp_path, which, b"{}", counts, capsys)
            good = check_saved.good
        data = bytearray(good[which])
        kind = i % 4
        if kind == 0:
            data = data[: rng.integers(len(data))]
        elif kind == 1:
            for k in rng.integers(len(data), size=rng.integers(1, 20)):
                data[k] = rng.integers(256)
        elif kind == 2:
            data = bytes(rng.integers(256, size=rng.integers(0, 300)).astype(np.uint8))
        else:
            meta = json.loads(good["solution.json"])
            key = sorted(meta)[rng.integers(len(meta))]
            meta[key] = [None, "x", -1, 1e308, {}, [[]]][rng.integers(6)]
            which, data = "solution.json", json.dumps(meta).encode()
        check_saved(tmp_path, which, bytes(data), counts, capsys)
    for argv in BAD_ARGV:
        check_argv(argv, tmp_path, counts, capsys)
    return counts


def test_malformed_inputs_ci(tmp_path, capsys):
    counts = fuzz_inputs(10, 8, tmp_path, capsys)
    assert sum(counts.values()) >= 10 + 8 + len(BAD_ARGV)


@pytest.mark.slow
def test_malformed_inputs_300(tmp_path, capsys):
    counts = fuzz_inputs(150, 150, tmp_path, capsys)
    with capsys.disabled():
        print(f"\nfuzz: {sum(counts.values())} malformed inputs, outcomes {dict(counts)}")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_any_text_as_toml_is_valid_or_one_line(text, tmp_path):
    check_toml(text, tmp_path, collections.Counter())


def test_an_input_error_is_a_value_error():
    assert issubclass(InputError, ValueError) and issubclass(config.ConfigError, InputError)
