"""Analysis reports: HTML and Markdown with figures, and ``report.json`` with every number shown.

A report is a list of :class:`Section` objects.  Each analysis module builds
its own sections (text, key numbers, tables, figure files it drew into the
report directory); :func:`write_report` lays them out.  Figures are PNG
files next to the HTML, referenced relatively, so the directory can be
moved or zipped as a whole.
"""
from __future__ import annotations

import html
import json
import math
import os
import tempfile
import shutil
from dataclasses import dataclass, field
from typing import Any

from meshflight.errors import MeshflightError
from meshflight.quantities import describe


@dataclass
class Section:
    """One part of a report.

    Attributes
    ----------
    title : str
    text : str
        Paragraphs (plain text; blank lines separate paragraphs).
    numbers : dict
        Name → value (with units in the name), shown as a table and stored in report.json.
    figures : list of (str, str)
        (file name relative to the report directory, caption).
    tables : list of (str, list[str], list[list])
        (caption, header, rows).
    key : str
        Key of this section in report.json (default: derived from the title).
    data : dict
        Extra machine-readable content for report.json (curves, vectors).
    units : dict
        Unit (or (unit, meaning)) of the numbers :data:`meshflight.quantities.QUANTITIES` cannot know,
        e.g. names with a value in them.
    downloads : list of (str, str)
        (file name relative to the report directory, what it holds), linked from the section.

    A table cell that is a 2-D array is shown as a matrix (a nested HTML table).
    """

    title: str
    text: str = ""
    numbers: dict = field(default_factory=dict)
    figures: list = field(default_factory=list)
    tables: list = field(default_factory=list)
    key: str = ""
    data: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    downloads: list = field(default_factory=list)

    def json_key(self) -> str:
        return self.key or "".join(c if c.isalnum() else "_" for c in self.title.lower()).strip("_")


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isinf(v):
            return "∞"
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, complex):
        return f"{v.real:.3g}{v.imag:+.3g}i"
    return str(v)


def _cell_html(v: Any) -> str:
    """A table cell: a 2-D array as a matrix (nested table), anything else as formatted text."""
    if hasattr(v, "ndim") and getattr(v, "ndim", 0) == 2:
        rows = "".join("<tr>" + "".join(f"<td>{x:.4g}</td>" for x in row) + "</tr>" for row in v.tolist())
        return f"<table class='matrix'>{rows}</table>" if v.size else "[ ]"
    return html.escape(_fmt(v))


def _cell_md(v: Any) -> str:
    if hasattr(v, "ndim") and getattr(v, "ndim", 0) == 2:
        return "[" + "; ".join(" ".join(f"{x:.4g}" for x in row) for row in v.tolist()) + "]"
    return _fmt(v)


def write_matrices(outdir: str, stem: str, matrices: dict) -> list[tuple[str, str]]:
    """Write ``stem.npz`` (numpy) and ``stem.json`` (nested lists) holding ``matrices`` (name → array or list
    of arrays, one per mode) into ``outdir``; return them as :attr:`Section.downloads`."""
    import numpy as np
    arrays = {}
    for name, m in matrices.items():
        if isinstance(m, (list, tuple)):
            arrays.update({f"{name}_{k}": np.asarray(a, float) for k, a in enumerate(m)})
        else:
            arrays[name] = np.asarray(m, float)
    np.savez(os.path.join(outdir, f"{stem}.npz"), **arrays)
    doc = {name: _jsonable([np.asarray(a, float).tolist() for a in m] if isinstance(m, (list, tuple))
                           else np.asarray(m, float).tolist()) for name, m in matrices.items()}
    with open(os.path.join(outdir, f"{stem}.json"), "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
    return [(f"{stem}.npz", f"numpy archive, np.load: {', '.join(arrays)}"),
            (f"{stem}.json", "JSON: " + ", ".join(f"{n} as a list per mode of rows" if isinstance(m, (list, tuple))
                                                  else f"{n} as rows" for n, m in matrices.items()))]


def _jsonable(v: Any):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, complex):
        return [v.real, v.imag]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "tolist"):
        return _jsonable(v.tolist())
    return v


CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
h1{border-bottom:2px solid #357;padding-bottom:.2em}h2{color:#357;margin-top:2em}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:.3em .7em;text-align:left}
th{background:#eef}figure{margin:1em 0}img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#555}.meta{color:#666;font-size:.9em}
table.matrix{margin:0;border-left:2px solid #444;border-right:2px solid #444}
table.matrix td{border:none;padding:.1em .5em;text-align:right;font-family:monospace}"""


def write_report(outdir: str, title: str, sections: list[Section], meta: dict | None = None) -> dict[str, str]:
    """Write ``report.html``, ``report.md`` and ``report.json`` into ``outdir``.

    Figures must already be in ``outdir``.  The three files are written to a
    temporary name and renamed, so a failure leaves no half-written report.

    Returns
    -------
    dict
        Paths of the written files by format.
    """
    os.makedirs(outdir, exist_ok=True)
    meta = meta or {}
    for s in sections:
        for f, _ in list(s.figures) + list(s.downloads):
            if not os.path.exists(os.path.join(outdir, f)):
                raise FileNotFoundError(f"report file {f!r} of section {s.title!r} was not written")
    # HTML
    h = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
         f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    if meta:
        h.append("<p class='meta'>" + " · ".join(f"{html.escape(str(k))}: {html.escape(_fmt(v))}"
                                              for k, v in meta.items()) + "</p>")
    h.append("<ul>" + "".join(f"<li><a href='#{s.json_key()}'>{html.escape(s.title)}</a></li>" for s in sections)
             + "</ul>")
    md = [f"# {title}", ""]
    if meta:
        md += [" · ".join(f"{k}: {_fmt(v)}" for k, v in meta.items()), ""]
    for s in sections:
        h.append(f"<h2 id='{s.json_key()}'>{html.escape(s.title)}</h2>")
        md += [f"## {s.title}", ""]
        for para in [p for p in s.text.split("\n\n") if p.strip()]:
            h.append(f"<p>{html.escape(para.strip())}</p>")
            md += [para.strip(), ""]
        if s.numbers:
            q = [(*describe(k, s.units), _fmt(v)) for k, v in s.numbers.items()]
            h.append("<table class='quantities'><tr><th>quantity</th><th>value</th><th>unit</th><th>meaning</th></tr>"
                     + "".join(f"<tr><td>{html.escape(lab)}</td><td>{html.escape(val)}</td><td>{html.escape(unit)}"
                               f"</td><td>{html.escape(mean)}</td></tr>" for lab, unit, mean, val in q) + "</table>")
            md += ["| quantity | value | unit | meaning |", "|---|---|---|---|"]
            md += [f"| {lab} | {val} | {unit} | {mean} |" for lab, unit, mean, val in q] + [""]
        for cap, header, rows in s.tables:
            h.append(f"<table><caption>{html.escape(cap)}</caption><tr>" +
                     "".join(f"<th>{html.escape(str(c))}</th>" for c in header) + "</tr>" +
                     "".join("<tr>" + "".join(f"<td>{_cell_html(c)}</td>" for c in r) + "</tr>" for r in rows)
                     + "</table>")
            md += [f"*{cap}*", "", "| " + " | ".join(map(str, header)) + " |", "|" + "---|" * len(header)]
            md += ["| " + " | ".join(_cell_md(c) for c in r) + " |" for r in rows] + [""]
        if s.downloads:
            h.append("<p>Download: " + " · ".join(f"<a href='{html.escape(f)}'>{html.escape(f)}</a> "
                                                  f"({html.escape(cap)})" for f, cap in s.downloads) + "</p>")
            md += ["Download: " + " · ".join(f"[{f}]({f}) ({cap})" for f, cap in s.downloads), ""]
        for f, cap in s.figures:
            h.append(f"<figure><img src='{html.escape(f)}' alt='{html.escape(cap)}'>"
                     f"<figcaption>{html.escape(cap)}</figcaption></figure>")
            md += [f"![{cap}]({f})", "", f"*{cap}*", ""]
    h.append("</body></html>")
    doc = {"title": title, "meta": _jsonable(meta)}
    for s in sections:
        doc[s.json_key()] = _jsonable({"title": s.title, "numbers": s.numbers, **s.data})
    paths = {}
    for name, content in (("report.html", "\n".join(h)), ("report.md", "\n".join(md)),
                          ("report.json", json.dumps(doc, indent=2))):
        fd, tmp = tempfile.mkstemp(dir=outdir, prefix=".tmp-")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(content)
        dst = os.path.join(outdir, name)
        os.chmod(tmp, 0o644)   # mkstemp makes it private; a report is meant to be shared
        os.replace(tmp, dst)
        paths[name.split(".")[1]] = dst
    return paths


class StagedDir:
    """A report directory built in a temporary sibling and moved into place on success.

    Use as a context manager: ``with StagedDir(out) as tmp: ...`` — figures
    are written into ``tmp``; on an exception nothing reaches ``out``.
    """

    def __init__(self, outdir: str):
        self.outdir = os.path.abspath(outdir)

    def __enter__(self) -> str:
        if os.path.exists(self.outdir) and not os.path.isdir(self.outdir):
            raise MeshflightError("output folder is an existing file", file=self.outdir)
        parent = os.path.dirname(self.outdir)
        try:
            os.makedirs(parent, exist_ok=True)
            self.tmp = tempfile.mkdtemp(dir=parent, prefix=".staging-")
        except OSError as e:
            raise MeshflightError(f"cannot create the output folder: {e.strerror or e}", file=self.outdir) from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        try:
            os.makedirs(self.outdir, exist_ok=True)
            for name in os.listdir(self.tmp):
                dst = os.path.join(self.outdir, name)
                if os.path.isdir(dst) and not os.path.islink(dst):
                    shutil.rmtree(dst)
                os.replace(os.path.join(self.tmp, name), dst)
        except OSError as e:
            raise MeshflightError(f"cannot move the output into place: {e.strerror or e}", file=self.outdir) from None
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
        return False
