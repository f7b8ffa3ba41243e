"""The report's HTML renderer (stiffopt.htmlreport): Markdown proper, figures, highlights."""
import re

import numpy as np
import pytest

from stiffopt import htmlreport
from stiffopt.report import table

MD = """# stiffopt: paper vs ours

Nakanishi et al., *Spatio-temporal stiffness optimization*, `code` and **bold**.

Settings: full run; versions {'stiffopt': '0.1.0', 'jax': '0.10.2'}.

## swing

{table}

![cost_vs_T](figures/cost_vs_T.png)

![A caption of my own](figures/cost_vs_T.png)
"""


@pytest.fixture
def page(tmp_path):
    from PIL import Image
    (tmp_path / "figures").mkdir()
    Image.fromarray(np.zeros((4, 4, 3), dtype=np.uint8)).save(tmp_path / "figures" / "cost_vs_T.png")
    rows = [("T* [s]", 0.806, "0.8065", "+0.1 %"), ("J", 37.815, "41.761", "+10.4 %"),
            ("J fixed", 9.528, "9.5896", "-3.5 %"), ("J 2", 1.624, "1.78", "weights differ")]
    md = MD.replace("{table}", table(rows))
    path = htmlreport.write(tmp_path, md)
    return path.read_text()


def test_markdown_is_rendered_not_printed(page):
    assert "<em>Spatio-temporal stiffness optimization</em>" in page
    assert "<code>code</code>" in page and "<strong>bold</strong>" in page
    body = page.split("<body>")[1]
    assert "*Spatio" not in body and "`code`" not in body and "**bold" not in body
    assert "|---|" not in body


def test_tables_become_tables_and_versions_a_table(page):
    assert page.count("<table") == 2
    assert '<table class="versions">' in page
    assert re.search(r"<td>jax</td>\s*<td><code>0.10.2</code></td>", page)
    assert "{'stiffopt'" not in page


def test_over_tolerance_differences_are_highlighted(page):
    hot = re.findall(r'<td class="over-tolerance"[^>]*>([^<]*)</td>', page)
    assert hot == ["+10.4 %", "-3.5 %"]          # 3 % tolerance; +0.1 % and text are not
    assert "beyond" in page and "3 %" in page      # the tolerance is stated


def test_figures_have_captions_and_are_embedded(page):
    caps = re.findall(r"<figcaption>([^<]*)</figcaption>", page)
    assert caps == [htmlreport.CAPTIONS["cost_vs_T"], "A caption of my own"]
    assert page.count('src="data:image/png;base64,') == 2


def test_tolerance_is_a_parameter():
    md = "| quantity | paper | stiffopt | difference |\n|---|---|---|---|\n| T | 1 | 1.02 | +2.0 % |\n"
    assert "over-tolerance" not in htmlreport.render(md).split("</style>")[1]
    assert 'class="over-tolerance"' in htmlreport.render(md, tolerance=0.01)
    with pytest.raises(ValueError, match="tolerance"):
        htmlreport.render(md, tolerance=-1)


def test_a_nan_difference_is_highlighted_as_missing():
    """A failed solve's NaN figure gives "+nan %": highlighted as missing (the pattern of
    numbers did not match it, so a NaN was the one result never marked)."""
    md = ("| quantity | paper | stiffopt | difference |\n|---|---|---|---|\n"
          "| T | 1 | nan | +nan % |\n| J | 1 | 1.0 | +0.0 % |\n")
    page = htmlreport.render(md).split("</style>")[1]
    hot = re.findall(r'<td class="over-tolerance" title="([^"]*)">([^<]*)</td>', page)
    assert hot == [("not a number: a result is missing or failed", "+nan %")]


def test_headline_rows_name_the_solve_status():
    from stiffopt import report
    res = {"paper": {"T_f": 0.777, "J": 2.98}, "T_f": 0.8, "J": 3.0,
           "final_error_m": 0.001, "replay_error_m": 0.001, "replay_feedback_error_m": 0.001,
           "replay_cost": 3.0, "dense_T_argmin": 0.8, "status": "MAX_ITERATIONS"}
    rows = report.rows_swing(res)
    assert rows[-1] == ("solve status", "-", "MAX_ITERATIONS", "not all CONVERGED")
    del res["status"]                     # results saved before the status was kept
    assert report.rows_swing(res)[-1][0] != "solve status"
