"""The documentation: the site builds, every public name is documented, and the docs agree
with the code and with the committed runs (issue 14: docs that disagree)."""
import importlib.util
import re
from pathlib import Path

import pytest

import stiffopt
from stiffopt import cli

ROOT = Path(__file__).resolve().parent.parent


def test_every_public_name_is_in_the_api_reference():
    api = (ROOT / "docs" / "api.md").read_text()
    missing = [n for n in stiffopt.__all__ if n != "__version__" and f"::: stiffopt.{n}\n" not in api]
    assert missing == []
    assert "__version__" in api


def test_every_example_has_a_tutorial_page():
    pages = " ".join(p.read_text() for p in (ROOT / "docs" / "tutorials").glob("*.md"))
    for script in (ROOT / "examples").glob("*.py"):
        assert f"examples/{script.name}" in pages, script.name


def test_docs_without_mkdocs_is_one_line_and_exit_2(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "mkdocs" else real(name, *a))
    assert cli.main(["docs", "--out", "unused"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'pip install ".[docs]"' in err


def test_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    assert cli.main(["docs", "--out", str(tmp_path / "site")]) == 0
    site = tmp_path / "site"
    for page in ("index.html", "tutorials/pendulum/index.html", "api/index.html",
                 "report.html"):
        assert (site / page).exists(), page
    api = (site / "api" / "index.html").read_text()
    assert "solve_spatiotemporal" in api and "HybridProblem" in api

def _text(rel):
    return " ".join((ROOT / rel).read_text().split())


def test_readme_says_which_optima_stopped_at_their_outer_cap():
    """Every J that docs/report.md lists with status MAX_ITERATIONS is marked in the README."""
    readme = (ROOT / "README.md").read_text().splitlines()
    capped = re.findall(r"([0-9]+\.[0-9]+) \(\d+, MAX_ITERATIONS\)",
                        (ROOT / "docs" / "report.md").read_text())
    assert capped
    for J in capped:
        short = f"{float(J):.1f}"
        rows = [r for r in readme if re.search(rf"\b{re.escape(short)}\b", r)]
        for r in rows:
            after = r[r.index(short):]
            assert re.match(rf"{re.escape(short)}[^|;]*\bcap\b", after), (J, r)


def test_findings_hop_counts_match_the_report():
    report, findings = _text("docs/report.md"), _text("docs/findings.md")
    m = re.search(r"\| hops in (\d+) s, complete \| [^|]* \| (\d+)", report)
    assert m, "report.md has no hop row"
    assert f"{m.group(2)} hops in {m.group(1)} s" in findings
    m = re.search(r"\| hops in (\d+) s, individual at the complete durations \| [^|]* \| (\d+)",
                  report)
    assert m and f"hops {m.group(2)} times in {m.group(1)} s" in findings
    assert not re.search(r"\b(99|100) (hops|times)", findings)


def test_findings_learning_rate_is_the_benchmarks():
    lr = re.search(r'"gradient", "gradient", \{"learning_rate": ([0-9.e-]+)\}',
                   (ROOT / "benchmarks" / "run.py").read_text()).group(1)
    rates = re.findall(r"learning rate ([0-9.]+)", _text("docs/findings.md"))
    assert rates and set(rates) == {lr}, (rates, lr)


def test_range_sweep_is_not_called_one_vmapped_program_on_a_cpu():
    findings = _text("docs/findings.md")
    assert "the whole sweep is one `vmap`-ed Algorithm 1" not in findings
    assert "loop over the targets" in findings


def test_hopping_docstring_says_what_is_counted():
    from stiffopt.experiments import hopping
    doc = " ".join(hopping.run_cycles.__doc__.split())
    assert "ahead of the hip" not in doc and "count_hops" in doc


def test_the_task_file_reference_is_the_schema():
    """docs/howto/task-files.md holds config.reference() (every key of SCHEMA, its range,
    default and meaning): a key added to the schema without a line there fails here."""
    from stiffopt import config
    page = (ROOT / "docs" / "howto" / "task-files.md").read_text()
    assert config.reference() in page
    for sec, table in config.SCHEMA.items():
        for k in table:
            assert f"`[{sec}] {k}`" in page, (sec, k)
    # the defaults are what a task without the key builds
    prob = config.build({})[0]
    d = config.defaults()
    assert prob.num_steps[0] == d["task.N"]
    assert list(map(float, prob.params["QT"])) == d["cost.QT"]
