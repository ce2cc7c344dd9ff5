"""The validation report: ``REPORT/index.html`` (one page per build) and ``REPORT/report.json``.

Per asset the page shows, for every view, the reference, candidate and FLIP error map side by
side (8-bit sRGB PNGs in ``REPORT/<asset>/``), the metrics table (one row per finding: measured
value, threshold, pass / fail), the effects used with the measured cost of the skipped ones, the
notes (how the scene was made, what was sanitised) and the verdict. report.json holds every
figure of the page and more (details of each finding, timings, config).
"""
from __future__ import annotations

import html
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .findings import json_safe


def write_png(path: Path, rgb: np.ndarray) -> None:
    """(h, w, 3) values in [0, 1] (already display-encoded) -> 8-bit PNG (lossless; compressed
    as the pipeline's maps are: export.images.png_write_attributes)."""
    import OpenImageIO as oiio

    from pipeline.export.images import png_write_attributes

    path = Path(path)
    img = np.clip(np.nan_to_num(np.asarray(rgb, np.float32)), 0.0, 1.0)
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise OSError(f"cannot create {path}: {oiio.geterror()}")
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
    png_write_attributes(spec)
    out.open(str(path), spec)
    out.write_image(img)
    out.close()


def _atomic_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em} h2{font-size:1.15em;margin-top:2em;border-top:1px solid #ccc;padding-top:.8em}
.pass{color:#0a7d2c;font-weight:bold} .fail{color:#b3261e;font-weight:bold}
table{border-collapse:collapse;margin:.5em 0;font-size:.85em}
td,th{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:top}
tr.bad td{background:#fde8e6} .views{display:flex;flex-wrap:wrap;gap:1.2em}
figure{margin:0} figcaption{font-size:.8em;color:#555}
.row img{width:256px;height:256px;image-rendering:auto;border:1px solid #ccc}
.small{font-size:.8em;color:#555}
"""


def _fmt(v) -> str:
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            return str(v)
        return f"{v:.4g}"
    return html.escape(str(v))


def _asset_html(a) -> str:
    e = html.escape
    cls = "pass" if a.verdict == "pass" else "fail"
    parts = [f'<h2 id="{e(a.name)}">{e(a.name)} — <span class="{cls}">{a.verdict.upper()}</span></h2>']
    if a.error:
        parts.append(f"<p class='fail'>{e(a.error)}</p>")
    fails = a.failures()
    if fails:
        parts.append("<ul>" + "".join(f"<li class='fail'>view {e(f.view or '-')}: {e(f.artifact)} — {e(f.message)}</li>"
                                      for f in fails) + "</ul>")
    eff = a.effects or {}
    if eff:
        cost = eff.get("cost_ms") or {}
        parts.append("<p><b>Effects used:</b> " + (e(", ".join(eff.get("used", []))) or "none") +
                     f" &nbsp; <b>supported:</b> {e(', '.join(eff.get('supported', [])) or 'none')}"
                     f" &nbsp; <b>skipped supported:</b> {e(', '.join(eff.get('skipped_supported', [])) or 'none')}"
                     + (f" &nbsp; <b>measured cost of the skipped ones:</b> {_fmt(cost.get('saved_ms'))} ms/frame "
                        f"(all {_fmt(cost.get('all_ms'))} ms vs chosen {_fmt(cost.get('chosen_ms'))} ms, "
                        f"view {e(str(cost.get('view')))})" if cost.get("all_ms") is not None else "") + "</p>")
        parts.append("<table><tr><th>effect</th><th>reason</th></tr>" + "".join(
            f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in (eff.get("reasons") or {}).items()) + "</table>")
    if a.images:
        parts.append("<div class='views'>")
        for view, files in a.images.items():
            row = a.views.get(view, {})
            cap = (f"view <b>{e(view)}</b> (azimuth {_fmt(row.get('azimuth'))}, elevation {_fmt(row.get('elevation'))})"
                   f" — FLIP {_fmt(row.get('flip_mean'))}, IoU {_fmt(row.get('silhouette_iou'))}, "
                   f"NaN px {_fmt(row.get('nan_pixels'))}, narrowest extent {_fmt(row.get('narrowest_extent_px'))} px"
                   + (f"<br><b>{e(row['judged'])}</b>" if row.get("judged") else ""))
            imgs = "".join(f"<img src='{e(files[k])}' alt='{e(k)}' title='{e(k)}'>"
                           for k in ("reference", "candidate", "flip") if k in files)
            parts.append(f"<figure><div class='row'>{imgs}</div><figcaption>{cap}<br>reference | candidate | "
                         f"FLIP error</figcaption></figure>")
        parts.append("</div>")
    parts.append("<table><tr><th>detector</th><th>artifact</th><th>view</th><th>measure</th><th>value</th>"
                 "<th>threshold</th><th>result</th><th>note</th></tr>")
    for f in a.findings:
        bad = f.failed
        parts.append(f"<tr class='{'bad' if bad else ''}'><td>{e(f.detector)}</td><td>{e(f.artifact)}</td>"
                     f"<td>{e(f.view or '-')}</td><td>{e(f.measure)}</td><td>{_fmt(f.value)}</td>"
                     f"<td>{e(f.op)} {_fmt(f.threshold)}</td><td class='{'fail' if bad else 'pass'}'>"
                     f"{'FAIL' if bad else 'ok'}</td><td>{e(f.message)}</td></tr>")
    parts.append("</table>")
    if a.skipped:
        parts.append("<p class='small'><b>Skipped detectors:</b> " + "; ".join(
            f"{e(k)} ({e(v)})" for k, v in a.skipped.items()) + "</p>")
    if a.notes:
        parts.append("<p class='small'><b>Notes:</b> " + "<br>".join(e(n) for n in a.notes) + "</p>")
    if a.timings:
        parts.append("<p class='small'><b>Time:</b> " + ", ".join(f"{e(k)} {v:.2f} s" for k, v in a.timings.items())
                     + "</p>")
    return "\n".join(parts)


def render_html(report) -> str:
    e = html.escape
    n_fail = sum(a.verdict != "pass" for a in report.assets.values())
    head = (f"<!doctype html><html><head><meta charset='utf-8'><title>lopoly validate — {e(report.out_dir)}</title>"
            f"<style>{_CSS}</style></head><body>")
    summary = (f"<h1>lopoly validate: {e(report.out_dir)} — "
               f"<span class='{'pass' if report.passed else 'fail'}'>{'PASS' if report.passed else 'FAIL'}</span></h1>"
               f"<p>{len(report.assets)} assets, {n_fail} failing; {report.config.size}² per view, "
               f"{len(report.config.views)} views; renderer {e(str(report.renderer_info.get('GL_RENDERER')))}; "
               f"{report.total_s:.1f} s.</p>")
    table = ["<table><tr><th>asset</th><th>verdict</th><th>failed artifacts</th><th>effects used</th>"
             "<th>worst FLIP</th><th>min IoU</th><th>time (s)</th></tr>"]
    for name, a in report.assets.items():
        flips = [v.get("flip_mean") for v in a.views.values() if v.get("flip_mean") is not None]
        ious = [v.get("silhouette_iou") for v in a.views.values() if v.get("silhouette_iou") is not None]
        arts = sorted({f.artifact for f in a.failed_findings})
        table.append(f"<tr class='{'' if a.verdict == 'pass' else 'bad'}'><td><a href='#{e(name)}'>{e(name)}</a></td>"
                     f"<td class='{'pass' if a.verdict == 'pass' else 'fail'}'>{e(a.verdict)}</td>"
                     f"<td>{e(', '.join(arts))}</td><td>{e(', '.join((a.effects or {}).get('used', [])))}</td>"
                     f"<td>{_fmt(max(flips)) if flips else '-'}</td><td>{_fmt(min(ious)) if ious else '-'}</td>"
                     f"<td>{_fmt(a.timings.get('total', 0.0))}</td></tr>")
    table.append("</table>")
    body = "\n".join(_asset_html(a) for a in report.assets.values())
    return head + summary + "\n".join(table) + body + "</body></html>\n"


def write_report(report, report_dir: Path) -> None:
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    _atomic_text(report_dir / "report.json", json.dumps(json_safe(report.as_dict()), indent=1, sort_keys=True) + "\n")
    _atomic_text(report_dir / "index.html", render_html(report))


__all__ = ["write_report", "render_html", "write_png"]
