"""The design study (``stiffopt reproduce design``, issue 17 part 4): its sweep files, the
definition of a reachable bar and range, the CLI's input errors; the quick run end to end
(slow)."""
import json

import numpy as np
import pytest

from stiffopt import cli, design_study as ds, sweep


def test_task_files_expand_to_the_grid_the_study_reads(tmp_path):
    grid = {"fixed_stiffness": [False, True], "kappa": [500.0, 771.0], "B": [0.03, 0.05],
            "d_target": [0.4, 0.45, 0.5]}
    tasks = sweep.load_tasks(ds.write_tasks(tmp_path / "t.toml", grid))
    assert len(tasks) == 2 * 2 * 2 * 3
    first = tasks[0]["config"]
    assert first["task"]["N"] == ds.N_STEPS and first["actuator"]["kappa"] == 500.0
    assert first["task"]["fixed_stiffness"] is False
    assert {t["config"]["task"]["d_target"] for t in tasks} == {0.4, 0.45, 0.5}


def _row(d, err, status="CONVERGED", fixed=False, kappa=771.0, B=0.03):
    return {"d_target": d, "final_error_m": err, "status": status, "fixed_stiffness": fixed,
            "kappa": kappa, "B": B, "J": 1.0}


def test_reachable_means_final_error_within_tolerance_of_a_solve_that_did_not_fail():
    t = [0.40, 0.45, 0.50, 0.55, 0.60]
    rows = [_row(0.40, 0.02), _row(0.45, ds.TOLERANCE), _row(0.50, float("nan")),
            _row(0.55, 0.001), _row(0.60, 0.0, status="NON_FINITE"),
            _row(0.40, 0.001, fixed=True), _row(0.45, 0.5, fixed=True)]
    m = ds.reach_maps(rows, [771.0], [0.03], t)
    v, f = m["variable"], m["fixed"]
    assert (v["min"][0, 0], v["max"][0, 0], v["count"][0, 0]) == (0.45, 0.55, 2)
    assert v["holes"][0, 0]                                       # 0.50 missed inside
    assert (f["min"][0, 0], f["max"][0, 0], f["holes"][0, 0]) == (0.40, 0.40, False)
    none = ds.reach_maps(rows, [300.0], [0.03], t)["variable"]
    assert np.isnan(none["max"][0, 0]) and none["count"][0, 0] == 0
    F = ds.grid_weighted_cost(rows, [771.0], [0.03], [0.40, 0.45], fixed=False)
    assert F[0, 0] == 2.0


def test_a_failed_task_leaves_its_cell_out_of_the_cost_and_is_drawn():
    """An ERROR row (J None) or a NON_FINITE one makes its cell's sum NaN (it raised a
    TypeError, after the sweeps had run), and the cost figure marks it on the axis."""
    rows = [_row(0.40, 0.001), {**_row(0.45, None, status="ERROR"), "J": None},
            _row(0.40, 0.001, kappa=500.0), {**_row(0.45, 0.0, status="NON_FINITE", kappa=500.0),
                                             "J": float("nan")}]
    F = ds.grid_weighted_cost(rows, [771.0, 500.0], [0.03], [0.40, 0.45], fixed=False)
    assert np.all(np.isnan(F))
    res = {"cost_curves": {k: {"771": [(0.40, 1.0, 0.001, "CONVERGED"),
                                       (0.45, None, None, "ERROR")]} for k in ds.KINDS}}
    fig = ds.cost_figure(res)
    marks = [ln for ln in fig.axes[0].lines if ln.get_marker() == "v"]
    assert len(marks) == 1 and list(marks[0].get_xdata()) == [0.45]


def test_design_rows_say_none_and_show_a_nan_error():
    g = {"kappa": [ds.PAPER["kappa"]], "B": [ds.PAPER["B"]]}
    empty = {"max": [[None]], "min": [[None]]}
    cd = {"kappa": 771.0, "B": 0.03, "evaluations": 3, "message": "ok", "F": 1.0,
          "F_paper_design": 1.2, "final_errors_m": [0.004, float("nan"), 0.006],
          "statuses": ["CONVERGED", "MAX_ITERATIONS", "CONVERGED"]}
    res = {"tasks": 1, "sweep_seconds": [1.0, 1.0], "grid": g,
           "reach": {k: empty for k in ds.KINDS}, "codesign": {k: cd for k in ds.KINDS},
           "codesign_targets": [0.4, 0.5]}
    rows = ds.rows_design(res)
    text = {r[0]: r for r in rows}
    assert text["reachable range at the paper's design, variable [m]"][2] == "none"
    assert text["farthest reachable bar, fixed [m]"][2] == "none"
    err = text["co-design variable: max final error [m]"]
    assert err[2] == "nan" and err[3] == "2 of 3 CONVERGED, 1 MAX_ITERATIONS"
    assert text["co-design variable: sum J*"][3].startswith("co-design saving")


def test_cli_design_rejects_bad_workers_before_running(tmp_path, capsys):
    assert cli.main(["reproduce", "design", "--quick", "--out", str(tmp_path / "d"),
                     "--workers", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers" in err[0]
    assert not (tmp_path / "d").exists()
    assert cli.main(["reproduce", "swing", "--quick", "--out", str(tmp_path / "s"),
                     "--workers", "2"]) == 2
    assert "--workers: only for design" in capsys.readouterr().err


@pytest.mark.slow
def test_quick_design_study_end_to_end(tmp_path):
    out = tmp_path / "design"
    assert cli.main(["reproduce", "design", "--quick", "--out", str(out), "--workers", "0",
                     "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["tasks"] == 2 * 2 * 2 * 3 + 2 * 3 * 3
    for kind in ds.KINDS:
        cd = res["codesign"][kind]
        assert cd["F"] <= cd["F_paper_design"]          # L-BFGS-B starts at the paper's design
        assert ds.BOUNDS["act.kappa"][0] <= cd["kappa"] <= ds.BOUNDS["act.kappa"][1]
    assert (out / "reach_heatmaps.png").stat().st_size > 10000
    assert (out / "cost_vs_distance.png").stat().st_size > 10000
    assert ds.rows_design(res)
