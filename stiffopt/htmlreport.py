"""The HTML version of a report: Markdown rendered by the ``markdown`` library, styled.

:func:`render` turns the ``report.md`` written by :mod:`stiffopt.report` into one
self-contained HTML page (figures embedded as data URIs, so the file can be mailed or
archived alone):

* Markdown proper (``tables``, ``fenced_code``): emphasis, code, links and tables are
  rendered, never printed literally;
* every image that stands in its own paragraph becomes a ``<figure>`` with a
  ``<figcaption>``: its alt text, or, where the alt text is only the file's stem (as the
  generated reports write it), the caption of :data:`CAPTIONS`;
* the ``versions {...}`` line becomes a table of the package versions;
* in a table whose header has a ``difference`` column, a relative difference such as
  ``+4.1 %`` whose size exceeds ``tolerance`` (default :data:`TOLERANCE`, the 3 % of the
  paper-reproduction tests in ``tests/test_experiments.py``) gets the class
  ``over-tolerance`` and is highlighted; the page states the tolerance.
"""
from __future__ import annotations

import ast
import base64
import html
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import markdown
import numpy as np
from markdown.extensions import Extension
from markdown.treeprocessors import Treeprocessor

TOLERANCE = 0.03
"""Relative paper-vs-ours difference above which a table cell is highlighted."""

CAPTIONS = {
    "cost_vs_T": "Single swing: the optimal cost of fixed-duration solves against the duration "
                 "T; the temporal optimum T* sits at the minimum.",
    "fig3_swing": "Single swing (as the paper's Fig. 3) at the optimal T (blue) and at fixed "
                  "T = 0.70 ... 0.90 s (grey): the robot's motion, joint and servo angles, "
                  "joint torque, spring tension and joint stiffness.",
    "swing": "Animation of the optimal swing.",
    "variable_vs_fixed": "Variable stiffness against the best fixed stiffness (Sect. 4.4): "
                         "elbow angle, pre-tension command and servo, spring tension.",
    "reachable_range": "Final gripper error against the target distance, variable and fixed "
                       "stiffness; the reachable range is where the error is below 1 cm.",
    "fig5_multiswing": "Multi-swing brachiation with optimized switching times (as the "
                       "paper's Fig. 5).",
    "multiswing_mismatch": "Multi-swing under parameter and grasp-timing mismatch (the "
                           "sample count is in the table: 200 per level in a full run): the "
                           "share of movements with all three grasps within 1 cm, open "
                           "loop, feedback and state-triggered feedback.",
    "multiswing": "Animation of the multi-swing movement.",
    "cycles": "Hopping: forward velocity in event-based running with the complete-cycle "
              "feedback law, the individual (phase-by-phase) one, and the individual one at "
              "the complete cycle's durations.",
    "fig10_hopping_push": "Hopping with pushes (+150 N at 1 s, -250 N at 2 s, shaded), as the "
                          "paper's Fig. 10.",
    "robustness_map": "Hopping: recovery (green) from 0.05 s pushes by their force and "
                      "their instant within the cycle, complete-cycle and individual "
                      "controllers.",
    "hopping": "Animation of the hopper.",
}

_PERCENT = re.compile(r"^\s*([+-]?(?:\d+(?:\.\d+)?|nan|inf))\s*%")
_VERSIONS = re.compile(r"^(?P<pre>.*?)versions (?P<dict>\{.*?\})\.?\s*$", re.M)

CSS = """
body { font: 16px/1.55 -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif;
       color: #1f2328; max-width: 62rem; margin: 2rem auto; padding: 0 1.5rem; }
h1 { font-size: 1.9rem; border-bottom: 2px solid #d0d7de; padding-bottom: .3rem; }
h2 { font-size: 1.4rem; margin-top: 2.5rem; border-bottom: 1px solid #d0d7de;
     padding-bottom: .2rem; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace;
       font-size: .88em; background: #f3f4f6; padding: .1em .3em; border-radius: 4px; }
pre { background: #f6f8fa; padding: .8rem 1rem; overflow-x: auto; border-radius: 6px; }
pre code { background: none; padding: 0; }
table { border-collapse: collapse; margin: 1rem 0; font-size: .92rem; width: 100%; }
th, td { border: 1px solid #d0d7de; padding: .35rem .6rem; text-align: left;
         vertical-align: top; }
th { background: #eef1f4; font-weight: 600; }
tbody tr:nth-child(even) { background: #f8f9fa; }
td.over-tolerance { background: #fff1c2; color: #7a4d00; font-weight: 600; }
table.versions { width: auto; }
figure { margin: 1.5rem 0; text-align: center; }
figure img { max-width: 100%; border: 1px solid #e5e7eb; }
figcaption { font-size: .9rem; color: #57606a; margin-top: .4rem; }
p.tolerance { font-size: .9rem; color: #57606a; }
p.tolerance span { background: #fff1c2; color: #7a4d00; font-weight: 600; padding: 0 .3em; }
"""


def _versions_table(match: re.Match) -> str:
    try:
        v = ast.literal_eval(match.group("dict"))
    except (ValueError, SyntaxError):
        return match.group(0)
    if not isinstance(v, dict):
        return match.group(0)
    pre = match.group("pre").strip().rstrip(";").strip()
    pre = f"{pre}." if pre and not pre.endswith(".") else pre
    rows = "\n".join(f"| {k} | `{val}` |" for k, val in v.items())
    return (f"{pre}\n\n" if pre else "") + f"| package | version |\n|---|---|\n{rows}\n"


class _Figures(Treeprocessor):
    """Images alone in a paragraph -> <figure> with a caption; data URIs; highlights."""

    def __init__(self, md, base: Path, tolerance: float):
        super().__init__(md)
        self.base, self.tolerance = base, tolerance

    def run(self, root):
        for p in list(root.iter("p")):
            kids = list(p)
            if len(kids) == 1 and kids[0].tag == "img" and not (p.text or "").strip() \
                    and not (kids[0].tail or "").strip():
                img = kids[0]
                src = img.get("src", "")
                alt = img.get("alt", "")
                caption = CAPTIONS.get(alt, alt) if alt == Path(src).stem else alt
                p.tag, p.text = "figure", None
                p.attrib.clear()
                cap = ET.SubElement(p, "figcaption")
                cap.text = caption
        for img in root.iter("img"):
            img.set("src", self._embed(img.get("src", "")))
        for table in root.iter("table"):
            self._highlight(table)

    def _embed(self, src: str) -> str:
        f = self.base / src
        if src.startswith(("data:", "http:", "https:")) or not f.is_file():
            return src
        mime = {".gif": "image/gif", ".svg": "image/svg+xml", ".jpg": "image/jpeg",
                ".jpeg": "image/jpeg"}.get(f.suffix.lower(), "image/png")
        return f"data:{mime};base64,{base64.b64encode(f.read_bytes()).decode()}"

    def _highlight(self, table):
        head = [("".join(th.itertext())).strip().lower() for th in table.iter("th")]
        if head == ["package", "version"]:
            table.set("class", "versions")
        if "difference" not in head:
            return
        col = head.index("difference")
        body = table.find("tbody")
        for tr in (body if body is not None else []):
            cells = list(tr)
            if col >= len(cells):
                continue
            m = _PERCENT.match("".join(cells[col].itertext()))
            if m and not np.isfinite(float(m.group(1))):       # a missing or failed result
                cells[col].set("class", "over-tolerance")
                cells[col].set("title", "not a number: a result is missing or failed")
            elif m and abs(float(m.group(1))) > 100 * self.tolerance:
                cells[col].set("class", "over-tolerance")
                cells[col].set("title", f"beyond the {100 * self.tolerance:g} % tolerance")


class _ReportExtension(Extension):
    def __init__(self, base: Path, tolerance: float):
        super().__init__()
        self.base, self.tolerance = base, tolerance

    def extendMarkdown(self, md):
        md.treeprocessors.register(_Figures(md, self.base, self.tolerance), "stiffopt_fig", 5)


def render(md_text: str, base=".", tolerance: float = TOLERANCE) -> str:
    """A complete HTML page of the Markdown ``md_text``.

    Args:
        md_text: the report's Markdown.
        base: folder that relative image paths are read from (embedded as data URIs).
        tolerance: relative difference (0.03 = 3 %) beyond which a ``difference`` cell is
            highlighted.

    Returns:
        the HTML document as a string.
    """
    if not (0 < tolerance < 10):
        raise ValueError(f"tolerance: expected a relative difference in (0, 10), "
                         f"received {tolerance!r}")
    text = _VERSIONS.sub(_versions_table, md_text, count=1)
    conv = markdown.Markdown(extensions=["tables", "fenced_code",
                                         _ReportExtension(Path(base), tolerance)])
    body = conv.convert(text)
    m = re.search(r"<h1>(.*?)</h1>", body)
    title = re.sub("<[^>]+>", "", m.group(1)) if m else "stiffopt report"
    note = (f'<p class="tolerance">Differences from the paper beyond '
            f'&plusmn;{100 * tolerance:g} % (the tolerance of the reproduction tests) are '
            f'<span>highlighted</span>.</p>')
    if "<th>difference</th>" in body:       # after the first paragraph (the citation)
        i = body.find("</p>")
        body = body[:i + 4] + "\n" + note + body[i + 4:] if i >= 0 else note + body
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{CSS}</style>\n</head>\n"
            f"<body>\n{body}\n</body>\n</html>\n")


def write(out, md_text: str, tolerance: float = TOLERANCE) -> Path:
    """Write ``out/report.html`` rendered from ``md_text`` (images relative to ``out``)."""
    from .io import atomic_write
    out = Path(out)
    page = render(md_text, base=out, tolerance=tolerance)
    atomic_write(out / "report.html", lambda fh: fh.write(page.encode()))
    return out / "report.html"


__all__ = ["render", "write", "TOLERANCE", "CAPTIONS"]
