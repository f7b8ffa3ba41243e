"""The documentation site: every public name documented, `stiffopt docs` builds it."""
import importlib.util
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
