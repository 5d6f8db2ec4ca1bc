"""``report.html``: one self-contained page per run, and one for ``cortege reproduce``.

A report is a single HTML file with everything inside it: the figures as base64 PNG data URIs,
the animation (``animation.gif`` as a data URI, ``.mp4``/``.webm`` as a ``<video>``), inline CSS,
no script, no font, no URL outside the file (an animation larger than :data:`MAX_EMBED_BYTES`
is linked by its path next to the report instead of embedded).  It opens the same from a mail
attachment, a CI artefact or a laptop without a network.

What a run's page shows, top to bottom: the verdict (:class:`cortege.analysis.verdict.Verdict`,
coloured by :attr:`~cortege.analysis.verdict.Verdict.status`, the one rule the notebook display uses too), its notes, the
certificates the run relies on, every certified bound against what the simulation measured
(``verdict.bounds``: the bound, its largest value over the compared samples, the measured
maximum and their largest sample-by-sample ratio), the run's scalars and the lines ``cortege
run`` prints, the animation, the figures, and every section of ``summary.json`` (folded).

The reproduction page (:func:`write_reproduction_report`, next to ``report.md``) has an overview
of the examples, then per example the thesis-against-cortege rows, the run verdict, the notes and
every figure the example wrote.

This module renders; it never simulates and never imports matplotlib (a result draws its own
figures, :meth:`cortege.runs.protocol.RunResult.figures`).
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

from ._version import __version__
from .analysis.verdict import RTOL
from .io import write_atomic

#: verdict status → (text colour, background): certified and every applicable bound held (ok);
#: certified, nothing violated, but some bound does not apply in this run (warn); not certified, a
#: bound violated, or an alarm such as a collision (fail)
VERDICT_COLOURS = {"ok": ("#1a7f37", "#dafbe1"), "warn": ("#9a6700", "#fff8c5"), "fail": ("#b42318", "#fee4e2")}
#: Verdict.status → the verdict's text colour, wherever it is drawn (report.html, the animation)
STATUS_COLOURS = {status: fg for status, (fg, _) in VERDICT_COLOURS.items()}
#: a bound check's status → its colour in the tables
BOUND_COLOURS = {"holds": "#1a7f37", "vacuous": "#9a6700", "not applicable": "#57606a", "violated": "#b42318"}
#: a reproduction row's verdict → its colour (the verdicts of :mod:`cortege.reproduce.report`, in its order)
ROW_COLOURS = {"matched": "#1a7f37", "differs": "#9a6700", "beyond": "#0969da"}
VERDICTS = tuple(ROW_COLOURS)
#: animation suffix → (element, MIME type)
ANIMATION_TYPES = {".gif": ("img", "image/gif"), ".mp4": ("video", "video/mp4"), ".webm": ("video", "video/webm")}
#: an animation larger than this is linked (relative path) rather than embedded
MAX_EMBED_BYTES = 48 * 2**20
#: the resolution of the figures drawn for a report (the notebook display uses 72)
REPORT_DPI = 100
#: a bound table longer than this is folded (open) under a count of its statuses
LONG_TABLE = 40
#: notes of the verdict shown before the rest are folded
NOTES_SHOWN = 10
#: list entries of summary.json shown inline before "… (n values)"
LIST_ITEMS = 12
#: rows of a list of records (e.g. per robot) shown before "… n more"
RECORD_ROWS = 60

CSS = """
:root { --fg: #1f2328; --muted: #57606a; --line: #d0d7de; --bg: #ffffff; --band: #f6f8fa; }
* { box-sizing: border-box; }
body { margin: 0 auto; max-width: 1280px; padding: 20px 28px 40px; color: var(--fg); background: var(--bg);
       font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", "Liberation Sans", sans-serif; }
h1 { font-size: 22px; margin: 0 0 4px; } h1 small { color: var(--muted); font-weight: normal; font-size: 15px; }
h2 { font-size: 17px; margin: 26px 0 8px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 15px; margin: 18px 0 6px; }
.meta { color: var(--muted); margin: 0 0 14px; }
.verdict { border-radius: 6px; padding: 12px 16px; margin: 10px 0 6px; border: 1px solid currentColor; }
.verdict .headline { font-weight: 600; font-size: 15px; margin: 0; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 13px; }
th, td { border: 1px solid var(--line); padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: var(--band); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.status { font-weight: 600; white-space: nowrap; }
pre { background: var(--band); border: 1px solid var(--line); border-radius: 6px; padding: 8px 10px;
      white-space: pre-wrap; overflow-wrap: anywhere; font-size: 12.5px; }
details { margin: 6px 0; } summary { cursor: pointer; color: var(--muted); }
.figures { display: grid; grid-template-columns: repeat(auto-fill, minmax(440px, 1fr)); gap: 14px; }
figure { margin: 0; border: 1px solid var(--line); border-radius: 6px; padding: 6px; background: #fff; }
figure.wide { grid-column: 1 / -1; }
figure img, figure video { display: block; max-width: 100%; height: auto; margin: 0 auto; }
figcaption { color: var(--muted); font-size: 12.5px; margin-top: 4px; text-align: center; }
.animation img, .animation video { max-width: 100%; height: auto; border: 1px solid var(--line); border-radius: 6px; }
.missing { color: #b42318; }
.scroll { overflow-x: auto; max-width: 100%; }
footer { margin-top: 30px; color: var(--muted); font-size: 12px; }
"""


# --------------------------------------------------------------------------- the verdict, in one place
def verdict_block(headline: str, status: str, element_id: str | None = "verdict") -> str:
    """The verdict as a coloured block (inline colours, so it renders without the report's CSS,
    e.g. in a notebook)."""
    fg, bg = VERDICT_COLOURS[status]
    ident = f" id='{html.escape(element_id)}'" if element_id else ""
    return (f"<div{ident} class='verdict {status}' data-status='{status}' style='color:{fg};background:{bg}'>"
            f"<p class='headline'>{html.escape(headline)}</p></div>")


# --------------------------------------------------------------------------- small renderers
def data_uri(data: bytes, mime: str) -> str:
    """``data:<mime>;base64,…`` of ``data``."""
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def figure_png(fig, dpi: int = REPORT_DPI) -> bytes:
    """A matplotlib Figure as PNG bytes (drawn by the figure itself: no matplotlib import here)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _num(x, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return html.escape(str(x))
    if math.isnan(v):
        return "—"
    return f"{v:.{digits}g}"


def _table(header: Iterable[str], rows: Iterable[Iterable[str]], numeric: Iterable[int] = (),
           optional: Iterable[int] = ()) -> str:
    """A table of already-escaped cells; columns in ``numeric`` right-aligned, columns in
    ``optional`` left out when every cell of theirs is empty."""
    header, rows = list(header), [list(r) for r in rows]
    empty = {j for j in optional if all(not r[j] for r in rows)}
    if empty:
        keep = [j for j in range(len(header)) if j not in empty]
        header, rows = [header[j] for j in keep], [[r[j] for j in keep] for r in rows]
        numeric = {keep.index(j) for j in numeric if j in keep}
    numeric = set(numeric)
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td class='num'>{c}</td>" if j in numeric else f"<td>{c}</td>"
                                    for j, c in enumerate(row)) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, or None when ``data`` is not a PNG."""
    if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


#: a figure wider than this (width / height) spans the whole row of the figure grid
WIDE_FIGURE = 1.9


def _figure_html(name: str, png: bytes, caption: str | None = None) -> str:
    text = html.escape(caption if caption is not None else name)
    size = png_size(png)
    wide = " class='wide'" if size and size[1] and size[0] / size[1] > WIDE_FIGURE else ""
    return (f"<figure{wide}><img alt='{html.escape(name)}' title='{html.escape(name)}' "
            f"src='{data_uri(png, 'image/png')}'/><figcaption>{text}</figcaption></figure>")


def _notes_html(notes) -> str:
    return "<ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>" if notes else ""


def _scalars_rows(scalars: Mapping[str, float]) -> list[list[str]]:
    return [[html.escape(k), _num(v)] for k, v in scalars.items()]


# --------------------------------------------------------------------------- a run
def _certificates_html(verdict) -> str:
    rows = []
    for c in verdict.certificates:
        status = "certified" if c.certified else "NOT CERTIFIED"
        colour = BOUND_COLOURS["holds" if c.certified else "violated"]
        rows.append([html.escape(c.name), f"<span class='status' style='color:{colour}'>{status}</span>",
                     html.escape(c.reason or "")])
    return _table(["certificate", "status", "why not"], rows, optional=(2,)) if rows else "<p>No certificate.</p>"


def bound_rows(verdict) -> list[list[str]]:
    """One row per :class:`cortege.analysis.verdict.BoundCheck`: robot, bound, status, the bound's
    shown value, its largest value over the compared samples, the simulated maximum, the largest
    sample-by-sample ratio (≤ 1 where it holds) and the reason (cells escaped)."""
    rows = []
    for b in verdict.bounds:
        c, unit = b.comparison, html.escape(b.unit.strip())
        shown = b.bound if b.bound is not None else c.bound_max
        colour = BOUND_COLOURS.get(b.status, "#1f2328")
        rows.append(["—" if b.robot is None else str(b.robot), html.escape(b.name),
                     f"<span class='status' style='color:{colour}'>{html.escape(b.status)}</span>",
                     f"{_num(shown)} {unit}", f"{_num(c.bound_max)} {unit}", f"{_num(c.measured_max)} {unit}",
                     f"{_num(c.allowance, 2)} {unit}", _num(c.ratio, 3), html.escape(b.reason or "")])
    return rows


def _bounds_html(verdict) -> str:
    rows = bound_rows(verdict)
    if not rows:
        return "<p>No bound was checked against a simulation.</p>"
    table = _table(["robot", "certified bound", "status", "bound (shown)", "bound, max over samples",
                    "simulated max", "allowance", "max ratio", "reason"], rows, numeric=(3, 4, 5, 6, 7),
                   optional=(8,))
    table = ("<p class='meta'>A bound holds where every recorded sample has measured ≤ (bound + allowance)·"
             f"(1 + {RTOL:g}) (the noise support's steady-state row: exactly, no allowance); the max ratio is "
             "max measured / (bound + allowance) over the same samples.</p>" + table)
    if len(rows) <= LONG_TABLE:
        return table
    counts: dict[str, int] = {}
    for b in verdict.bounds:
        counts[b.status] = counts.get(b.status, 0) + 1
    text = ", ".join(f"{n} {s}" for s, n in counts.items())
    return (f"<details open><summary>{len(rows)} bound checks: {html.escape(text)}</summary>"
            f"<div class='scroll'>{table}</div></details>")


def _leaf(value) -> str | None:
    """A summary.json value shown in one cell, or None when it is a nested structure."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return _num(value, 6) if not isinstance(value, str) else html.escape(value)
    if isinstance(value, list):
        if all(v is None or isinstance(v, (bool, int, float, str)) for v in value):
            shown = ", ".join(_num(v, 5) if not isinstance(v, str) else html.escape(v) for v in value[:LIST_ITEMS])
            more = f", … ({len(value)} values)" if len(value) > LIST_ITEMS else ""
            return f"[{shown}{more}]"
        if all(isinstance(v, list) and all(isinstance(w, (int, float)) or w is None for w in v) for v in value):
            size = sum(len(v) for v in value)
            if size <= 16:
                return "[" + "; ".join(", ".join(_num(w, 5) for w in v) for v in value) + "]"
            return f"({len(value)}×{len(value[0]) if value else 0} array: summary.json)"
    return None


def _records_table(records: list[dict]) -> str:
    keys: list[str] = []
    for r in records:
        for k, v in r.items():
            if k not in keys and _leaf(v) is not None:
                keys.append(k)
    rows = [[_leaf(r.get(k)) or "…" for k in keys] for r in records[:RECORD_ROWS]]
    more = f"<p>… {len(records) - RECORD_ROWS} more in summary.json</p>" if len(records) > RECORD_ROWS else ""
    return f"<div class='scroll'>{_table([html.escape(k) for k in keys], rows)}</div>{more}"


def _flat_rows(value, prefix: str, rows: list, tables: list) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat_rows(v, f"{prefix}.{k}" if prefix else str(k), rows, tables)
        return
    cell = _leaf(value)
    if cell is not None:
        rows.append([html.escape(prefix), cell])
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        tables.append((prefix, _records_table(value)))
    else:
        rows.append([html.escape(prefix), html.escape(f"({type(value).__name__}: summary.json)")])


def summary_sections_html(summary: Mapping) -> str:
    """Every section of ``summary.json`` but the header and the verdict (shown above), each folded:
    scalars and short lists inline, lists of records (per robot) as tables."""
    header = {"cortege_version", "scenario", "thesis", "description", "verdict"}
    parts = []
    for key, value in summary.items():
        if key in header:
            continue
        rows: list = []
        tables: list = []
        _flat_rows(value, "" if isinstance(value, dict) else key, rows, tables)
        body = _table(["field", "value"], rows) if rows else ""
        body += "".join(f"<h3>{html.escape(name)}</h3>{t}" for name, t in tables)
        parts.append(f"<details><summary>{html.escape(key)}</summary>{body}</details>")
    return "".join(parts)


def _animation_html(path: Path, base: Path | None) -> str:
    """The animation embedded as a data URI (or linked when it is larger than :data:`MAX_EMBED_BYTES`)."""
    path = Path(path)
    kind = ANIMATION_TYPES.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"animation = {str(path)!r}: cannot show a {path.suffix or 'suffix-less'} file; give a "
                         f"{', '.join(ANIMATION_TYPES)} file")
    if not path.is_file():
        raise FileNotFoundError(f"animation = {str(path)!r}: no such file; write it first (cortege animate) or pass "
                                "animation=None")
    element, mime = kind
    size = path.stat().st_size
    if size <= MAX_EMBED_BYTES:
        src = data_uri(path.read_bytes(), mime)
    else:  # too large for one page: linked next to the report (a file, never a network address)
        try:
            src = html.escape(path.resolve().relative_to(Path(base).resolve()).as_posix()) if base is not None else None
        except ValueError:
            src = None
        src = src or html.escape(path.resolve().as_uri())
    alt = html.escape(path.name)
    if element == "img":
        return f"<div class='animation'><img id='animation' alt='{alt}' src='{src}'/></div>"
    return (f"<div class='animation'><video id='animation' controls loop muted playsinline "
            f"src='{src}'>{alt}</video></div>")


def _run_figures(result, figures) -> list[tuple[str, bytes]]:
    """``[(name, PNG bytes)]``: drawn by the result (``figures`` None) or read from PNG files
    (``figures``: ``{name: path}``)."""
    if figures is None:
        return [(name, figure_png(fig)) for name, fig in result.figures().items()]
    return [(name, Path(p).read_bytes()) for name, p in figures.items()]


def run_fragment(result, dpi: int = 72) -> str:
    """The notebook display of a run (``RunResult._repr_html_``): name, verdict, notes, scalars,
    the run kind's lines and every figure (PNG, embedded)."""
    v = result.verdict
    parts = [f"<div class='cortege-run'><h4>{html.escape(result.scenario.name)} "
             f"<small>({html.escape(result.scenario.kind)} run)</small></h4>",
             verdict_block(v.headline(), v.status, element_id=None), _notes_html(v.notes),
             "<table>" + "".join(f"<tr><td>{k}</td><td>{x}</td></tr>" for k, x in _scalars_rows(result.scalars()))
             + "</table>",
             "<pre>" + html.escape("\n".join(result.detail_lines())) + "</pre>"]
    for name, fig in result.figures().items():
        uri = data_uri(figure_png(fig, dpi), "image/png")
        parts.append(f"<img alt='{html.escape(name)}' title='{html.escape(name)}' src='{uri}'/>")
    return "".join(parts) + "</div>"


def _page(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>{body}"
            f"<footer>Written by cortege {html.escape(__version__)}. Self-contained: every figure is embedded; "
            "nothing is loaded from elsewhere.</footer></body></html>\n")


def run_report_html(result, animation: Path | None = None, *, figures: Mapping[str, Path] | None = None,
                    base: Path | None = None) -> str:
    """The HTML text of a run's ``report.html`` (see the module docstring for what it shows).

    result : a :class:`cortege.runs.protocol.RunResult`.
    animation : a ``.gif``, ``.mp4`` or ``.webm`` file to embed, or None.
    figures : ``{name: PNG path}`` of figures already written, embedded as they are; None draws
        the result's figures (:meth:`~cortege.runs.protocol.RunResult.figures`), ``{}`` shows none.
    base : the report's folder (a too-large animation is linked relative to it).
    """
    v, s = result.verdict, result.scenario
    summary = result.summary()
    meta = [x for x in (s.thesis, s.description) if x]
    body = [f"<header><h1>{html.escape(s.name)} <small>{html.escape(s.kind)} run</small></h1>",
            f"<p class='meta'>{html.escape(' · '.join(meta))}</p></header>" if meta else "</header>",
            verdict_block(v.headline(), v.status)]
    if v.notes:
        more = v.notes[NOTES_SHOWN:]
        body.append(f"<h2>Notes</h2>{_notes_html(v.notes[:NOTES_SHOWN])}" + (
            f"<details><summary>{len(more)} more notes</summary>{_notes_html(more)}</details>" if more else ""))
    body.append(f"<h2>Certificates</h2>{_certificates_html(v)}")
    body.append(f"<h2>Certified bounds against the simulation</h2>{_bounds_html(v)}")
    lines = result.detail_lines() + result.safety_lines()
    body.append("<h2>Key numbers</h2>" + _table(["quantity", "value"], _scalars_rows(result.scalars()), numeric=(1,))
                + "<pre>" + html.escape("\n".join(lines)) + "</pre>")
    sim = summary.get("simulation")
    if isinstance(sim, dict):
        body.append("<p class='meta'>" + html.escape(", ".join(f"{k} = {_leaf(x) if _leaf(x) is not None else '…'}"
                                                              for k, x in sim.items())) + "</p>")
    if animation is not None:
        body.append(f"<h2>Animation</h2>{_animation_html(Path(animation), base)}")
    shown = _run_figures(result, figures)
    if shown:
        body.append("<h2>Figures</h2><div class='figures'>"
                    + "".join(_figure_html(name, png, f"{name}.png") for name, png in shown) + "</div>")
    body.append(f"<h2>summary.json</h2>{summary_sections_html(summary)}")
    return _page(f"cortege: {s.name}", "".join(body))


def written_figures(out: str | Path, result) -> dict[str, Path]:
    """``{name: out/name.png}`` for the result's figures that exist in ``out`` (what
    :meth:`~cortege.runs.protocol.RunResult.write` wrote), in the result's order."""
    out = Path(out)
    names = list(result.figure_makers()) + list(result._safety_figure_makers())
    return {n: out / f"{n}.png" for n in names if (out / f"{n}.png").is_file()}


def write_run_report(out: str | Path, result, animation: str | Path | None = None, *,
                     figures: Mapping[str, Path] | None = None) -> Path:
    """Write ``out/report.html`` atomically and return its path.

    animation : the file to embed; None embeds ``out/animation.gif`` (or ``.mp4``, ``.webm``) when
        there is one; False embeds none.
    figures : as :func:`run_report_html` (``{name: path}`` of PNGs written, e.g. by
        :meth:`~cortege.runs.protocol.RunResult.write_figures`; None draws them again).
    """
    out = Path(out)
    if animation is False:
        animation = None
    elif animation is None:
        animation = next((out / f"animation{sfx}" for sfx in ANIMATION_TYPES if (out / f"animation{sfx}").is_file()),
                         None)
    text = run_report_html(result, animation, figures=figures, base=out)
    return write_atomic(out / "report.html", lambda p: p.write_text(text, encoding="utf-8"))


# --------------------------------------------------------------------------- cortege reproduce
def _example_html(out: Path, rep) -> str:
    counts = {v: sum(r.verdict == v for r in rep.rows) for v in VERDICTS}
    parts = [f"<section id='example-{html.escape(rep.example_id)}'><h2>{html.escape(rep.title)}</h2>",
             f"<p class='meta'>{html.escape(', '.join(f'{n} {v}' for v, n in counts.items()))}</p>"]
    if rep.verdict:
        parts.append(verdict_block(f"Run verdict: {rep.verdict}", rep.status,
                                   element_id=f"verdict-{rep.example_id}"))
    rows = [[html.escape(r.quantity), html.escape(r.thesis), html.escape(r.cortege),
             f"<span class='status' style='color:{ROW_COLOURS.get(r.verdict, '#1f2328')}'>{html.escape(r.verdict)}</span>",
             html.escape(r.reason)] for r in rep.rows]
    parts.append(_table(["quantity", "thesis", "cortege", "verdict", "reason"], rows, optional=(4,)))
    parts += [f"<p>{html.escape(n)}</p>" for n in rep.notes]
    folder = out / rep.example_id
    figs, listed = [], set()
    for caption, rel in rep.figures.items():
        path = folder / rel
        listed.add(path.resolve())
        if path.is_file():
            figs.append(_figure_html(rel, path.read_bytes(), caption))
        else:
            figs.append(f"<p class='missing'>figure file missing: {html.escape(str(path))}</p>")
    if figs:
        parts.append("<div class='figures'>" + "".join(figs) + "</div>")
    more = sorted(p for p in folder.glob("*.png") if p.resolve() not in listed) if folder.is_dir() else []
    if more:
        parts.append(f"<details><summary>{len(more)} more figures this example wrote</summary><div class='figures'>"
                     + "".join(_figure_html(p.name, p.read_bytes(), p.name) for p in more) + "</div></details>")
    return "".join(parts) + "</section>"


def reproduction_report_html(out: str | Path, reports) -> str:
    """The HTML text of the reproduction's ``report.html``: an overview of the examples (rows
    matched / differing / beyond, run verdicts), then each example's rows, verdict, notes and every
    figure it wrote in ``out/<id>/`` (the listed ones captioned, the others folded)."""
    out = Path(out)
    reports = list(reports)
    statuses = [r.status for r in reports if r.verdict]
    worst = "fail" if "fail" in statuses else "warn" if "warn" in statuses else "ok"
    totals = {v: sum(r.verdict == v for rep in reports for r in rep.rows) for v in VERDICTS}
    headline = (f"{len(reports)} example{'s' if len(reports) != 1 else ''}: "
                + ", ".join(f"{n} {v}" for v, n in totals.items())
                + f"; run verdicts: {statuses.count('ok')} certified with every bound holding"
                + (f", {statuses.count('warn')} with bounds not applicable" if "warn" in statuses else "")
                + (f", {statuses.count('fail')} failing" if "fail" in statuses else ""))
    overview = []
    for rep in reports:
        counts = [str(sum(r.verdict == v for r in rep.rows)) for v in VERDICTS]
        status = rep.status if rep.verdict else "ok"
        colour = VERDICT_COLOURS[status][0]
        overview.append([f"<a href='#example-{html.escape(rep.example_id)}'>{html.escape(rep.example_id)}</a>",
                         html.escape(rep.title), *counts,
                         f"<span style='color:{colour}'>{html.escape(rep.verdict or '—')}</span>"])
    body = ["<header><h1>cortege reproduction report</h1>",
            "<p class='meta'>Every number the thesis prints for the examples below, beside what cortege computes, "
            "certifies and simulates. <i>matched</i>: cortege obtains it; <i>differs</i>: it does not, and why; "
            "<i>beyond</i>: not printed by the thesis, certified or measured by cortege.</p></header>",
            verdict_block(headline, worst),
            _table(["example", "title", *VERDICTS, "run verdict"], overview, numeric=(2, 3, 4))]
    body += [_example_html(out, rep) for rep in reports]
    return _page("cortege reproduction report", "".join(body))


def write_reproduction_report(out: str | Path, reports) -> Path:
    """Write ``out/report.html`` (:func:`reproduction_report_html`) atomically, next to
    ``report.md``; returns its path."""
    out = Path(out)
    text = reproduction_report_html(out, reports)
    return write_atomic(out / "report.html", lambda p: p.write_text(text, encoding="utf-8"))
