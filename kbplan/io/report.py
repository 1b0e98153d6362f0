"""A plan as one self-contained HTML file to hand on (``kbplan report``; see docs/report.md).

The page needs no network and no kbplan to open: plotly.js is embedded whole, the figures are
PNG data URIs. It holds the scenario (its YAML), the tables the command line prints (summary,
planned against executed), an interactive 3D scene of the crane, cable, payload and every
obstacle shape with a time slider and a play button, the executed motions beside the plan, the
solver history of every run and the figures of ``kbplan plot``.

The page checks itself: when plotly has drawn every chart it sets ``data-rendered`` on
``<body>`` (the number of 3D scenes with a WebGL canvas, and the tables); every script error and
console error is counted in ``data-errors`` and listed in ``#console-errors``. ``make
report-check`` opens the file in headless Chromium and reads these.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table
from rich.text import Text

from kbplan.crane import symbolic as sym
from kbplan.errors import KbplanError
from kbplan.io.result import Result, Run, read_simulations
from kbplan.io.scene import RUN_COLOURS, nums, scene_figure


@dataclass
class StoredSimulation:
    """An executed motion as the result file keeps it (``<run>/simulations/<name>``)."""

    name: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    payload: np.ndarray
    metrics: dict[str, float]
    violations: list[str] = field(default_factory=list)
    attrs: dict[str, Any] = field(default_factory=dict)
    clearance_parts: Any = None

    @property
    def feasible(self) -> bool:
        return not self.violations


def stored_simulations(path: str | Path, run: str) -> list[StoredSimulation]:
    """The simulations stored with run ``run`` of the result file ``path``, by name."""
    out = []
    for name, d in sorted(read_simulations(path, run).items()):
        a = d["attrs"]
        out.append(StoredSimulation(
            name=name, t=d["t"], x=d["x"], u=d["u"], payload=d["payload"], metrics=d["metrics"],
            violations=[str(v) for v in np.atleast_1d(a.get("violations", []))],
            attrs={k: v for k, v in a.items() if k != "violations"},
            clearance_parts=d.get("clearance_parts")))
    return out


def plotly_js() -> str:
    """The plotly.js bundle of the installed plotly package (embedded whole in the page)."""
    try:
        return (resources.files("plotly") / "package_data" / "plotly.min.js").read_text("utf-8")
    except (ModuleNotFoundError, FileNotFoundError) as err:  # pragma: no cover - broken install
        raise KbplanError("the report embeds plotly.js from the plotly package, which is not "
                          f"installed ({err}); pip install 'plotly>=5.20,<8'") from None




# -- 2D charts ---------------------------------------------------------------------------------
def history_figure(result: Result) -> dict:
    """Every run's solver history per iteration: cost (10), constraint violation, ||Phi||."""
    data = []
    panels = (("cost_no_barrier", "cost (10)", "y"), ("max_violation", "violation [m]", "y2"),
              ("max_phi", "max ||Phi|| [m]", "y3"))
    for i, r in enumerate(result.runs):
        h = r.history or {}
        it = np.asarray(h.get("iter", np.arange(len(next(iter(h.values()), [])))), float)
        for key, label, yax in panels:
            if key not in h:
                continue
            v = np.abs(np.asarray(h[key], dtype=float))
            v = np.where(v > 0, v, np.nan)
            data.append({"type": "scatter", "mode": "lines+markers", "x": nums(it),
                         "y": nums(v), "yaxis": yax, "name": f"{r.name}: {label}",
                         "legendgroup": r.name,
                         "line": {"color": RUN_COLOURS[i % len(RUN_COLOURS)]},
                         "marker": {"size": 4}})
    layout = {"title": {"text": "solver history"}, "height": 620,
              "margin": {"t": 40, "l": 70, "r": 20, "b": 50},
              "xaxis": {"title": {"text": "iteration"}, "anchor": "y3"},
              "yaxis": {"title": {"text": "cost (10)"}, "type": "log", "domain": [0.7, 1.0]},
              "yaxis2": {"title": {"text": "violation [m]"}, "type": "log",
                         "domain": [0.36, 0.64]},
              "yaxis3": {"title": {"text": "max ||Phi|| [m]"}, "type": "log",
                         "domain": [0.0, 0.3]}}
    return {"data": data, "layout": layout}


def executed_figure(run: Run, sims: list[StoredSimulation], phi_max_deg: float | None) -> dict:
    """Planned against executed: the payload's top view, its height and the sway over time."""
    def sway(x: np.ndarray) -> np.ndarray:
        return np.degrees(np.abs(np.asarray(x, float)[:, sym.SWAY_ANGLES]).max(axis=1))

    pay = np.asarray(run.payload, float)
    data = [{"type": "scatter", "mode": "markers", "x": nums(pay[:, 0]), "y": nums(pay[:, 1]),
             "name": "plan", "legendgroup": "plan", "marker": {"color": "#000", "size": 4}},
            {"type": "scatter", "mode": "markers", "x": nums(run.t), "y": nums(pay[:, 2]),
             "xaxis": "x2", "yaxis": "y2", "showlegend": False, "legendgroup": "plan",
             "marker": {"color": "#000", "size": 4}},
            {"type": "scatter", "mode": "markers", "x": nums(run.t), "y": nums(sway(run.x)),
             "xaxis": "x3", "yaxis": "y3", "showlegend": False, "legendgroup": "plan",
             "marker": {"color": "#000", "size": 4}}]
    for i, s in enumerate(sims):
        c = RUN_COLOURS[(i + 1) % len(RUN_COLOURS)]
        step = max(1, len(s.t) // 600)
        p, tt = np.asarray(s.payload, float)[::step], np.asarray(s.t, float)[::step]
        sw = sway(s.x)[::step]
        line = {"color": c, "width": 1.5}
        data += [{"type": "scatter", "mode": "lines", "x": nums(p[:, 0]), "y": nums(p[:, 1]),
                  "name": s.name, "legendgroup": s.name, "line": line},
                 {"type": "scatter", "mode": "lines", "x": nums(tt), "y": nums(p[:, 2]),
                  "xaxis": "x2", "yaxis": "y2", "showlegend": False, "legendgroup": s.name,
                  "line": line},
                 {"type": "scatter", "mode": "lines", "x": nums(tt), "y": nums(sw),
                  "xaxis": "x3", "yaxis": "y3", "showlegend": False, "legendgroup": s.name,
                  "line": line}]
    shapes = []
    if phi_max_deg is not None and math.isfinite(phi_max_deg):
        shapes.append({"type": "line", "xref": "x3 domain", "x0": 0, "x1": 1, "yref": "y3",
                       "y0": phi_max_deg, "y1": phi_max_deg,
                       "line": {"dash": "dash", "color": "#000", "width": 1}})
    layout = {"title": {"text": f"{run.name}: planned against executed on the continuous crane"},
              "height": 560, "margin": {"t": 50, "l": 60, "r": 20, "b": 50}, "shapes": shapes,
              "xaxis": {"title": {"text": "x [m]"}, "domain": [0.0, 0.42]},
              "yaxis": {"title": {"text": "y [m]"}, "scaleanchor": "x"},
              "xaxis2": {"title": {"text": "t [s]"}, "domain": [0.55, 1.0], "anchor": "y2",
                         "matches": "x3"},
              "yaxis2": {"title": {"text": "payload z [m]"}, "domain": [0.56, 1.0],
                         "anchor": "x2"},
              "xaxis3": {"title": {"text": "t [s]"}, "domain": [0.55, 1.0], "anchor": "y3"},
              "yaxis3": {"title": {"text": "max(|phi1|, |phi2|) [deg]"}, "domain": [0.0, 0.44],
                         "anchor": "x3"}}
    return {"data": data, "layout": layout}


# -- HTML --------------------------------------------------------------------------------------
def table_html(table: Table) -> str:
    """A Rich table as an HTML table (its title the caption; Rich markup dropped)."""
    def plain(v: Any) -> str:
        if isinstance(v, Text):
            return v.plain
        return Text.from_markup(str(v)).plain

    cols = table.columns
    n = max((len(c._cells) for c in cols), default=0)
    head = "".join(f"<th>{html.escape(plain(c.header))}</th>" for c in cols)
    body = []
    for i in range(n):
        cells = []
        for j, c in enumerate(cols):
            v = plain(c._cells[i]) if i < len(c._cells) else ""
            cls = ' class="bad"' if v.strip() in ("VIOLATED", "diverged") else ""
            tag = "th" if j == 0 else "td"
            cells.append(f"<{tag}{cls}>{html.escape(v)}</{tag}>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    title = plain(table.title) if table.title else ""
    cap = f"<caption>{html.escape(title)}</caption>" if title else ""
    return (f'<table class="kb">{cap}<thead><tr>{head}</tr></thead><tbody>'
            + "".join(body) + "</tbody></table>")


def _png(fig) -> str:
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=90)
    finally:
        fig.clear()
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;
max-width:1400px;padding:0 16px 40px;color:#222}
h1{font-size:1.4em;margin:14px 0 2px}h2{font-size:1.2em;border-bottom:1px solid #ccc;
padding-bottom:3px;margin-top:28px}
.verdict{font-size:1.1em;padding:6px 10px;border-radius:4px;display:inline-block}
.ok{background:#e3f4e3;color:#145214}.no{background:#fbe3e3;color:#7a1010}
table.kb{border-collapse:collapse;margin:10px 0;font-size:0.9em}
table.kb caption{text-align:left;font-weight:bold;padding:4px 0}
table.kb th,table.kb td{border:1px solid #ddd;padding:3px 8px}
table.kb td{text-align:right;font-variant-numeric:tabular-nums}
table.kb th{text-align:left;font-weight:normal;background:#fafafa}
table.kb thead th{font-weight:bold;background:#eee}
td.bad,th.bad{color:#b00000;font-weight:bold}
pre{background:#f6f6f6;padding:8px;overflow:auto;max-height:420px;font-size:0.85em}
.fig img{max-width:100%;border:1px solid #eee;margin:6px 0}
.meta{color:#666;font-size:0.9em}
.top{display:grid;grid-template-columns:minmax(0,3fr) minmax(0,2fr);gap:16px;align-items:start}
@media (max-width:1000px){.top{grid-template-columns:1fr}}
#console-errors{color:#b00000}
"""

# The page's self-check (see the module's docstring): errors first, then the charts.
_CHECK_JS = """
(function(){
  var errs=[];
  function note(m){errs.push(String(m));if(document.body)document.body.dataset.errors=errs.length;
    var e=document.getElementById('console-errors');if(e){var li=document.createElement('li');
    li.textContent=String(m);e.appendChild(li);}}
  window.addEventListener('error',function(ev){note(ev.message||'script error');});
  window.addEventListener('unhandledrejection',function(ev){note(ev.reason||'rejection');});
  var ce=console.error;console.error=function(){note(Array.prototype.join.call(arguments,' '));
    return ce.apply(console,arguments);};
  window.kbplanCharts=function(charts){
    document.body.dataset.errors=errs.length;
    var jobs=charts.map(function(c){
      var el=document.getElementById(c.id);
      return Plotly.newPlot(el,c.fig.data,c.fig.layout,{responsive:true,displaylogo:false})
        .then(function(gd){return c.fig.frames?Plotly.addFrames(gd,c.fig.frames):gd;});});
    Promise.all(jobs).then(function(){
      var scenes=0;document.querySelectorAll('.scene3d').forEach(function(d){
        if(d.querySelector('canvas'))scenes++;});
      document.body.dataset.rendered='scenes='+scenes+' tables='+
        document.querySelectorAll('table.kb tbody tr').length+' charts='+charts.length;
    }).catch(function(e){note(e);});
  };
})();
"""


def _verdict(result: Result, sims: dict[str, list[StoredSimulation]]) -> tuple[str, bool]:
    from kbplan.sim.verify import verified

    ok = bool(result.runs) and all(verified(r, sims.get(r.name, [])) for r in result.runs)
    n = sum(len(v) for v in sims.values())
    if ok and n:
        return (f"executable: every plan converged, keeps every hard constraint, and every "
                f"executed verify case ({n}) keeps them on the continuous crane"), True
    if ok:
        return "solved: converged, every hard constraint met (not executed on the continuous "\
               "crane: no verify case in this file)", True
    return "NOT executable: a plan or an executed verify case violates a hard constraint or "\
           "did not converge (see the tables)", False


def _head(result: Result, sims: dict[str, list[StoredSimulation]], source: str) -> list[str]:
    """The title, where the result comes from, the verdict and the list of console errors."""
    e = html.escape
    text, ok = _verdict(result, sims)
    meta = [f"from {e(source)}" if source else "", f"planned {e(result.created)}",
            ", ".join(f"{k.removesuffix('_version')} {e(v)}"
                      for k, v in sorted(result.versions.items()))]
    return [f"<h1>kbplan report: {e(result.scenario_name)}</h1>",
            f'<p class="meta">{" &middot; ".join(m for m in meta if m)}</p>',
            f'<p class="verdict {"ok" if ok else "no"}" id="verdict">{e(text)}</p>',
            '<ul id="console-errors"></ul>']


def _summary(result: Result, sims: dict[str, list[StoredSimulation]], tables: list[Table],
             charts: list[dict]) -> list[str]:
    """The 3D scene of each run beside the summary table, the other tables and the
    violations (the scenes appended to ``charts``)."""
    e = html.escape
    parts = ['<div class="top"><div>']
    for i, r in enumerate(result.runs):
        cid = f"scene{i}"
        parts.append(f'<div class="scene3d" id="{cid}"></div>')
        charts.append({"id": cid, "fig": scene_figure(result, r, sims.get(r.name, []))})
    parts.append("<p class=\"meta\">3D scene: drag to turn, scroll to zoom; the slider and "
                 "the play button move the crane through the plan. Grey, see-through: "
                 "obstacles only reported, not kept clear.</p></div><div>")
    parts += [table_html(t) for t in tables[:1]]
    parts.append("</div></div>")
    if len(tables) > 1:
        parts.append("<h2>Planned against executed</h2>")
        parts += [table_html(t) for t in tables[1:]]
    for r in result.runs:
        for v in r.violations:
            parts.append(f'<p class="bad">{e(r.name)}: {e(v)}</p>')
    return parts


def _figures(result: Result) -> list[str]:
    """The figures of kbplan plot as embedded PNG images."""
    from kbplan.io.plots import make_figures

    e = html.escape
    parts = ["<h2>Figures</h2>"]
    for name, fig in make_figures(result).items():
        parts.append(f'<div class="fig"><img alt="{e(name)}" id="fig-{e(name)}" '
                     f'src="{_png(fig)}"></div>')
    return parts


def _page(title: str, parts: list[str], charts: list[dict]) -> str:
    """The whole page: styles, scripts (plotly inlined), the parts and the charts' data."""
    payload = json.dumps(charts, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    js = plotly_js().replace("</script", "<\\/script")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>kbplan report: {html.escape(title)}</title>"
            f"<style>{_CSS}</style>\n<script>{_CHECK_JS}</script>\n"
            f"<script>{js}</script>\n"
            "</head><body>\n" + "\n".join(parts)
            + "\n<script id=\"kbplan-data\" type=\"application/json\">"
            + payload + "</script>\n"
            "<script>kbplanCharts(JSON.parse(document.getElementById('kbplan-data')"
            ".textContent));</script>\n</body></html>\n")


def report_html(result: Result, sims: dict[str, list[StoredSimulation]],
                tables: list[Table], source: str = "", phi_max_deg: float | None = None,
                figures: bool = True) -> str:
    """The report page of ``result`` (``sims``: run name -> its stored simulations; ``tables``:
    those the command line prints, shown as they are)."""
    charts: list[dict] = []
    parts = _head(result, sims, source)
    # the first run's 3D scene beside the summary table (what a screenshot of the page shows)
    parts += _summary(result, sims, tables, charts)
    executed = [(r, sims[r.name]) for r in result.runs if sims.get(r.name)]
    if executed:
        parts.append("<h2>Executed motions beside the plan</h2>")
        for i, (r, ss) in enumerate(executed):
            cid = f"executed{i}"
            parts.append(f'<div class="chart" id="{cid}"></div>')
            charts.append({"id": cid, "fig": executed_figure(r, ss, phi_max_deg)})
    parts.append("<h2>Solver history</h2><div class=\"chart\" id=\"history\"></div>")
    charts.append({"id": "history", "fig": history_figure(result)})
    if figures:
        parts += _figures(result)
    parts.append("<h2>Scenario</h2>")
    parts.append(f'<pre id="scenario">{html.escape(result.scenario_yaml)}</pre>')
    return _page(result.scenario_name, parts, charts)


def write_report(html_text: str, out: Path) -> Path:
    """Write the page atomically (a temporary name beside it, then renamed)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        tmp.write_text(html_text, encoding="utf-8")
        tmp.replace(out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out


__all__ = ["StoredSimulation", "report_html", "scene_figure", "stored_simulations",
           "table_html", "write_report"]
