"""`lopoly validate`: judge every built asset of an OUT folder by rendering and by its files.

Public API::

    report = validate_build(out_dir, report_dir=None, config=None)   # ValidationReport
    report.passed                 # every asset passed
    report.failures()             # [Failure(asset, view, artifact, message)], one per failed finding
    report.assets["rock"].verdict # "pass" | "fail"

Per asset (validator/inputs.py reads it back from files only): choose the effects from its
settings, material and scene (validator/selection.py), render reference (hi-poly, no maps) and
candidate (lo-poly + maps) from ``config.views`` at ``config.size``², run every detector of
validator/detectors/ that applies, measure what the skipped effects would have cost, and give
the verdict: "fail" when any finding fails (or the asset cannot be validated: not built,
unreadable USD, hi-poly reference missing, a detector raising), else "pass". With
``report_dir`` the HTML page, report.json and the PNGs are written there (validator/report.py).

One Renderer (one EGL context) serves the whole build; shader variants compile once for all
assets. Assets are validated one after the other, or with ``jobs`` > 1 on that many worker
processes, each with its own Renderer (much of a validation is single-threaded numpy and FLIP).
"""
from __future__ import annotations

import json
import time
import traceback
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

from .context import AssetContext
from .detectors import all_detectors, view_flip
from .findings import Finding
from .inputs import load_asset
from .thresholds import ValidateConfig, as_config


@dataclass(frozen=True)
class Failure:
    asset: str
    view: str | None
    artifact: str
    message: str
    detector: str = ""

    def line(self) -> str:
        return f"FAIL {self.asset} view={self.view or '-'} artifact={self.artifact}: {self.message}"


@dataclass
class AssetReport:
    name: str
    verdict: str = "fail"
    findings: list[Finding] = field(default_factory=list)
    skipped: dict = field(default_factory=dict)  # detector -> reason
    effects: dict = field(default_factory=dict)
    views: dict = field(default_factory=dict)  # view -> {flip_mean, silhouette_iou, nan_pixels, camera}
    timings: dict = field(default_factory=dict)  # seconds
    notes: list[str] = field(default_factory=list)
    images: dict = field(default_factory=dict)  # view -> {"reference", "candidate", "flip"} paths (report-relative)
    scene: dict = field(default_factory=dict)
    error: str | None = None

    @property
    def failed_findings(self) -> list[Finding]:
        return [f for f in self.findings if f.failed]

    def failures(self) -> list[Failure]:
        out = []
        for f in self.failed_findings:
            cmp = ">=" if f.op == ">=" else "<="
            msg = f"{f.measure} = {f.value:.4g} (must be {cmp} {f.threshold:.4g}) [{f.detector}]"
            if f.message:
                msg += f" {f.message}"
            out.append(Failure(self.name, f.view, f.artifact, msg, f.detector))
        return out

    def as_dict(self) -> dict:
        return {"name": self.name, "verdict": self.verdict, "error": self.error,
                "failed_artifacts": sorted({f.artifact for f in self.failed_findings}),
                "findings": [f.as_dict() for f in self.findings], "skipped_detectors": dict(self.skipped),
                "effects": self.effects, "views": self.views, "timings_s": self.timings, "notes": list(self.notes),
                "images": self.images, "scene": self.scene}


@dataclass
class ValidationReport:
    out_dir: str
    config: ValidateConfig
    assets: dict[str, AssetReport] = field(default_factory=dict)
    renderer_info: dict = field(default_factory=dict)
    total_s: float = 0.0
    report_dir: str | None = None

    @property
    def passed(self) -> bool:
        return all(a.verdict == "pass" for a in self.assets.values())

    def failures(self) -> list[Failure]:
        return [f for a in self.assets.values() for f in a.failures()]

    def as_dict(self) -> dict:
        return {"tool": "lopoly validate", "out_dir": self.out_dir, "passed": self.passed,
                "summary": {n: a.verdict for n, a in self.assets.items()}, "total_s": round(self.total_s, 3),
                "renderer": self.renderer_info, "config": self.config.as_dict(),
                "detectors": [d.info() for d in all_detectors()],
                "assets": {n: a.as_dict() for n, a in self.assets.items()}}


def _fail_finding(artifact: str, message: str) -> Finding:
    return Finding("validate", artifact, None, message, 1.0, 0.0, "<=", message)


def validate_asset(out_dir: Path, name: str, entry: dict, renderer, config: ValidateConfig,
                   image_dir: Path | None = None, helper=None) -> AssetReport:
    """Judge one manifest entry (never raises: problems become failed findings). helper: a
    validator.spare_core.SpareCore the detectors' prefetch may hand pure work to (None: all of
    it here); the findings are the same either way."""
    rep = AssetReport(name)
    t0 = time.perf_counter()
    if entry.get("status") not in ("ok", "warning"):
        err = (entry.get("error") or {}).get("message", "build failed")
        rep.findings.append(_fail_finding("not_built", f"the build failed: {err}"))
        rep.error = err
        return rep
    inputs = load_asset(out_dir, name, entry, meanwhile=_import_kernels)
    rep.scene = inputs.scene.as_dict() if inputs.scene is not None else {}
    if inputs.usd is None:
        rep.findings.append(_fail_finding("unreadable_usd", inputs.usd_error or "cannot read the USD"))
        rep.error = inputs.usd_error
        return rep
    rep.notes += (inputs.scene.notes if inputs.scene else []) + inputs.notes
    if inputs.environment_note:
        rep.notes.append(inputs.environment_note)
    ctx = AssetContext(inputs, config, renderer, helper=helper)
    try:
        try:
            _ = ctx.mesh, ctx.material
        except Exception as exc:  # the data cannot even be drawn
            rep.findings.append(_fail_finding("unrenderable", f"cannot build render data: {exc}"))
            rep.error = str(exc)
            return rep
        rep.effects = ctx.selection.as_dict()
        if ctx.reference is None:
            rep.findings.append(_fail_finding("reference_missing", ctx.reference_error or "no hi-poly reference"))
        detectors = all_detectors()
        if ctx.helper.concurrent:
            _prefetch(ctx, [d for d in detectors if d.name not in config.disabled_detectors])
        for det in detectors:
            if det.name in config.disabled_detectors:
                rep.skipped[det.name] = "disabled in the config"
                continue
            try:
                why = det.applies(ctx)
                if why is not None:
                    rep.skipped[det.name] = why
                    continue
                with ctx.timed(f"detector:{det.name}"):
                    rep.findings.extend(det.check(ctx))
            except Exception as exc:  # a detector that cannot judge fails the asset, loudly
                tb = traceback.format_exc(limit=4)
                rep.findings.append(Finding(det.name, "detector_error", None, "detector raised", 1.0, 0.0, "<=",
                                            f"{type(exc).__name__}: {exc}", {"traceback": tb}))
        try:
            rep.effects["cost_ms"] = ctx.effect_cost()
        except Exception as exc:
            rep.effects["cost_ms"] = {"error": f"{type(exc).__name__}: {exc}"}
        for v in ctx.views:
            cam = ctx.cameras[v.name]
            row = {"azimuth": v.azimuth, "elevation": v.elevation, "camera_eye": list(cam.eye),
                   "narrowest_extent_px": round(ctx.view_extent_px[v.name], 3)}
            coarse = ctx.too_coarse(v.name)
            if coarse:
                row["judged"] = coarse
                rep.notes.append(f"silhouette / FLIP not judged in view {v.name}: {coarse}")
            for f in rep.findings:
                if f.view == v.name:
                    row.setdefault("measures", {})[f"{f.detector}:{f.artifact}:{f.measure}"] = f.value
                    if f.artifact == "flip_error":
                        row["flip_mean"] = f.value
                    elif f.artifact == "silhouette_mismatch":
                        row["silhouette_iou"] = f.value
                    elif f.artifact == "nan_pixels":
                        row["nan_pixels"] = int(f.value)
            rep.views[v.name] = row
        if image_dir is not None and ctx.reference is not None:
            with ctx.timed("report_images"):
                rep.images = _write_images(ctx, image_dir)
        rep.notes += [n for n in ctx.notes if n not in rep.notes]
        if ctx.gl_stale:
            rep.notes.append(f"stale GL error flags drained before renders: {ctx.gl_stale[:5]}")
        rep.verdict = "fail" if any(f.failed for f in rep.findings) else "pass"
    finally:
        rep.timings = dict(ctx.timings)
        rep.timings["total"] = round(time.perf_counter() - t0, 4)
        ctx.close()
    return rep


def _import_kernels() -> None:
    """Import the compiled kernels' module (numba's start-up), which the uv, texel and image
    checks load anyway, while load_asset's threads decode the textures."""
    import pipeline.compute.kernels  # noqa: F401


def _prefetch(ctx: AssetContext, detectors: list) -> None:
    """Each detector's prefetch (the ones that have one and apply), before any detector runs. An
    error is left for the detector's check to meet again and report."""
    from .detectors.base import Detector

    for det in detectors:
        if type(det).prefetch is Detector.prefetch:
            continue
        try:
            if det.applies(ctx) is None:
                det.prefetch(ctx)
        except Exception:  # check() raises it again, and it becomes a detector_error finding there
            pass


def _write_images(ctx: AssetContext, image_dir: Path) -> dict:
    from .metrics import magma, tonemap
    from .report import write_png

    out = {}
    image_dir.mkdir(parents=True, exist_ok=True)
    for v in ctx.views:
        try:
            f = view_flip(ctx, v.name)
        except Exception:
            continue
        ref, cand = ctx.render(v.name, "ref"), ctx.render(v.name, "cand")
        files = {}
        for label, img in (("reference", tonemap(ref.color)), ("candidate", tonemap(cand.color)),
                           ("flip", magma(f["map"]))):
            p = image_dir / f"{v.name}_{label}.png"
            write_png(p, img)
            files[label] = f"{image_dir.name}/{p.name}"
        out[v.name] = files
    return out


def validate_build(out_dir, report_dir=None, config=None, only: list[str] | None = None,
                   on_asset=None, renderer=None, jobs: int = 1, spare_core: bool = False) -> "ValidationReport":
    """Validate every asset of ``out_dir``'s manifest (see the module docstring).

    out_dir: a build output folder (``OUT/manifest.json`` + ``OUT/<asset>/``). report_dir: where
    to write index.html, report.json and the images (None: nothing is written). config:
    ValidateConfig, a ``[validate]`` dict or a TOML path (validator/thresholds.py). only: asset
    names to validate (default all). on_asset(name, AssetReport) is called after each asset.
    renderer: a validator.render.Renderer to use (and leave open) instead of a new one — saves
    the shader compiles when validating several builds in one process.
    jobs: assets validated at once, each worker a fresh interpreter with its own Renderer
    (_validate_in_workers); the findings are the same as one after the other. With a renderer
    given, or one asset, or jobs 1: in this process.
    spare_core: when validating in this process on a machine with a core to spare, FLIP runs on
    a helper process beside the renders (validator.spare_core; the same findings).
    Raises ConfigError for a bad config and LopolyError when there is no manifest.
    """
    from pipeline.errors import LopolyError

    from .render import Renderer

    t0 = time.perf_counter()
    cfg = as_config(config)
    out_dir = Path(out_dir)
    manifest_path = out_dir / "manifest.json"
    if not manifest_path.is_file():
        raise LopolyError(f"{out_dir} has no manifest.json (not a lopoly build output)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise LopolyError(f"cannot read {manifest_path}: {exc}") from None
    entries = manifest.get("assets", {})
    if only:
        unknown = [n for n in only if n not in entries]
        if unknown:
            raise LopolyError(f"--only names assets not in the manifest: {', '.join(unknown)}")
        entries = {n: entries[n] for n in only}
    report = ValidationReport(str(out_dir), cfg, report_dir=str(report_dir) if report_dir else None)
    rdir = Path(report_dir) if report_dir else None
    workers = max(1, min(int(jobs), len(entries)))
    if renderer is None and workers > 1:
        report.renderer_info = _validate_in_workers(out_dir, entries, cfg, rdir, workers, report, on_asset)
        return _finish(report, rdir, t0)
    from .spare_core import SpareCore, spare_core_free

    with ExitStack() as stack:  # left in reverse: the context, the renderer, the helper
        helper = stack.enter_context(SpareCore()) if spare_core and spare_core_free(workers) else None
        r = renderer
        if r is None:
            r = Renderer()
            stack.callback(r.release)
        # Make r's EGL context current for the whole run (and restore the previous one after): the
        # Renderer does not do it per draw, so after another Renderer was created and released in
        # this thread its draws would silently read back garbage.
        stack.enter_context(r.ctx)
        info = r.info
        report.renderer_info = {k: info.get(k) for k in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}
        for name in sorted(entries):
            rep = validate_asset(out_dir, name, entries[name], r, cfg,
                                 image_dir=(rdir / name) if rdir is not None else None, helper=helper)
            report.assets[name] = rep
            if on_asset is not None:
                on_asset(name, rep)
    return _finish(report, rdir, t0)


def _finish(report: "ValidationReport", rdir: Path | None, t0: float) -> "ValidationReport":
    report.total_s = time.perf_counter() - t0
    if rdir is not None:
        from .report import write_report

        write_report(report, rdir)
    return report


_WORKER_RENDERER = None  # a validation worker's Renderer, its context current for the worker's life


def _start_worker() -> None:
    global _WORKER_RENDERER
    from .render import Renderer

    _WORKER_RENDERER = Renderer()
    _WORKER_RENDERER.ctx.__enter__()


def _validate_one(out_dir: Path, name: str, entry: dict, cfg: ValidateConfig, image_dir: Path | None):
    """In a worker: (the asset's AssetReport, the worker's GL renderer strings)."""
    info = _WORKER_RENDERER.info
    rep = validate_asset(out_dir, name, entry, _WORKER_RENDERER, cfg, image_dir=image_dir)
    return rep, {k: info.get(k) for k in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}


def _validate_in_workers(out_dir: Path, entries: dict, cfg: ValidateConfig, rdir: Path | None, workers: int,
                         report: "ValidationReport", on_asset) -> dict:
    """validate_build's assets on ``workers`` spawned processes (a fresh interpreter each: this
    process may hold an EGL context or threads that a forked child must not inherit), each with
    one Renderer for all the assets it is given; report.assets filled in name order. A worker that
    dies (a native crash) breaks the pool: every asset not finished by then fails as
    ``validator_crash`` with the cause. Returns the renderer strings."""
    import concurrent.futures as cf
    import multiprocessing as mp

    info: dict = {}
    done: dict[str, AssetReport] = {}
    with cf.ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_start_worker) as pool:
        futures = {pool.submit(_validate_one, out_dir, name, entries[name], cfg,
                               (rdir / name) if rdir is not None else None): name
                   for name in most_triangles_first(entries)}
        for future in cf.as_completed(futures):
            name = futures[future]
            try:
                rep, info = future.result()
            except Exception as exc:  # the worker died (a native crash) or could not start
                rep = AssetReport(name)
                why = f"validation worker failed: {type(exc).__name__}: {exc}"
                rep.findings.append(_fail_finding("validator_crash", why))
                rep.error = why
            done[name] = rep
            if on_asset is not None:
                on_asset(name, rep)
    for name in sorted(done):
        report.assets[name] = done[name]
    return info


def most_triangles_first(entries: dict) -> list[str]:
    """The manifest's asset names in the order the workers take them: the most hi-poly triangles
    first (the reference's renders and probes grow with them), ties by name, so that a large
    asset is not the last one left running alone (longest-processing-time-first)."""

    def triangles(name: str) -> int:
        count = (entries[name].get("triangles") or {}).get("input")
        return count if isinstance(count, int) else 0

    return sorted(sorted(entries), key=triangles, reverse=True)


__all__ = ["validate_build", "validate_asset", "ValidationReport", "AssetReport", "Failure"]
