"""Fixtures and builders shared by several test modules.

- ``renderer``: one headless Renderer (one EGL context) per test module, released at its end.
  The renderer is part of the project: if it cannot be imported or cannot create its context,
  the tests that use it fail (they are never skipped).
- ``draw``: render through a Renderer and check that no output pixel is NaN / Inf.
- ``box_corners`` / ``flat_box``: an axis-aligned box with per-face (hard) normals, per-face
  uvs and tangents, CCW outward, as per-corner arrays or as a RenderMesh.
- ``staging_leftovers``: what a build left in OUT/.staging (nothing, once every asset is done).
- ``build_library``: a folder of input files and an assets.toml built with the real batch, every
  asset asserted built.
- ``gltf_validator``: the Khronos glTF-Validator (npm package ``gltf-validator``, pinned), installed
  once with npm into the user's cache and run through scripts/gltf_validate.mjs; a failed install
  fails the tests that use it (never a skip).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import numpy as np
import pytest

from pipeline.run.build import STAGING_DIR


@pytest.fixture(scope="module")
def renderer():
    from validator.render import Renderer  # imported by the tests that render, not at collection

    r = Renderer()
    yield r
    r.release()


def draw(renderer, *args, **kw):
    """``renderer.render(*args, **kw)``, asserting finite colour / coverage / ground, a depth
    without NaN, and a float32 (h, w, 3) colour image."""
    res = renderer.render(*args, **kw)
    for name in ("color", "coverage", "ground"):
        arr = getattr(res, name)
        assert np.isfinite(arr).all(), f"non-finite pixels in {name}"
    assert not np.isnan(res.depth).any()
    h, w = res.color.shape[:2]
    assert res.color.shape == (h, w, 3) and res.color.dtype == np.float32
    return res


def box_corners(lo, hi) -> list[np.ndarray]:
    """Axis-aligned box [lo, hi] as per-corner (points, normals, uvs, tangents) of 12 triangles:
    shapes (12, 3, 3), (12, 3, 3), (12, 3, 2), (12, 3, 4). CCW outward, per-face frames: the face
    of normal n has tangent = the next axis after n's (sign +1) and uvs (0, 0)..(1, 1) over it."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    pts, nrm, uvs, tan = [], [], [], []
    for axis in range(3):
        for sgn in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sgn
            t = np.zeros(3)
            t[(axis + 1) % 3] = 1.0
            b = np.cross(n, t)
            c = centre + n * half
            ht, hb = np.abs(t) @ half, np.abs(b) @ half
            quad = [c - t * ht - b * hb, c + t * ht - b * hb, c + t * ht + b * hb, c - t * ht + b * hb]
            quv = [(0, 0), (1, 0), (1, 1), (0, 1)]
            for tri in ((0, 1, 2), (0, 2, 3)):
                pts.append([quad[k] for k in tri])
                uvs.append([quv[k] for k in tri])
                nrm.append([n] * 3)
                tan.append([np.append(t, 1.0)] * 3)
    return [np.asarray(a) for a in (pts, nrm, uvs, tan)]


def flat_box(*boxes):
    """RenderMesh of one or more boxes, each given as (lo, hi) (see ``box_corners``)."""
    from validator.scene import RenderMesh

    parts = [box_corners(lo, hi) for lo, hi in boxes]
    pts, nrm, uvs, tan = (np.concatenate([p[i] for p in parts]) for i in range(4))
    return RenderMesh.from_corners(pts.reshape(-1, 3), np.arange(pts.shape[0] * 3).reshape(-1, 3), nrm, uvs, tan)


def flat_cube(size: float = 1.0, centre=(0.0, 0.0, 0.0)):
    """RenderMesh of the cube of edge ``size`` centred at ``centre`` (see ``box_corners``)."""
    c = np.asarray(centre, float)
    return flat_box((c - size / 2, c + size / 2))


def staging_leftovers(out_root: Path) -> list[Path]:
    """Entries left in ``out_root/.staging`` (an absent folder leaves none)."""
    staging = Path(out_root) / STAGING_DIR
    return sorted(staging.iterdir()) if staging.is_dir() else []


def build_library(src: Path, toml: str, out: Path, jobs: int = 2) -> tuple[Path, dict]:
    """Write ``toml`` as src/assets.toml, build every asset of ``src`` into ``out`` (run_batch,
    ``jobs`` workers), assert each is "ok"; (out, the manifest's assets)."""
    from pipeline.config import discover_jobs, load_config
    from pipeline.run.batch import BatchOptions, run_batch

    (src / "assets.toml").write_text(toml)
    manifest = run_batch(discover_jobs(src, load_config(src / "assets.toml")), out, BatchOptions(jobs=jobs))
    bad = {n: e.get("error") for n, e in manifest["assets"].items() if e["status"] != "ok"}
    assert not bad, bad
    return out, manifest["assets"]


GLTF_VALIDATOR_VERSION = "2.0.0-dev.3.10"  # npm gltf-validator; its reports name it (validatorVersion)
ROOT = Path(__file__).resolve().parents[1]


def gltf_validator_prefix() -> Path:
    """The npm --prefix holding gltf-validator@GLTF_VALIDATOR_VERSION: $XDG_CACHE_HOME (or ~/.cache)
    /lopoly/gltf-validator-<version>, installed there on first use. The install goes to a fresh
    folder renamed into place, so concurrent test runs never see half an install. Fails the
    calling test when node or npm is missing or the install fails."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "lopoly"
    prefix = cache / f"gltf-validator-{GLTF_VALIDATOR_VERSION}"
    package = prefix / "node_modules" / "gltf-validator" / "package.json"
    if not package.is_file():
        for tool in ("node", "npm"):
            if shutil.which(tool) is None:
                pytest.fail(f"{tool} not found: scripts/install_system_deps.sh installs nodejs and npm")
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache / f".gltf-validator-{uuid.uuid4().hex[:8]}"
        r = subprocess.run(["npm", "install", "--prefix", str(tmp), "--no-audit", "--no-fund", "--loglevel=error",
                            f"gltf-validator@{GLTF_VALIDATOR_VERSION}"], capture_output=True, text=True, timeout=600)
        if r.returncode != 0:
            shutil.rmtree(tmp, ignore_errors=True)
            pytest.fail(f"npm install gltf-validator@{GLTF_VALIDATOR_VERSION} failed:\n{r.stdout}\n{r.stderr}")
        try:
            os.replace(tmp, prefix)
        except OSError:  # another run installed it first
            shutil.rmtree(tmp, ignore_errors=True)
    installed = json.loads(package.read_text())["version"]
    if installed != GLTF_VALIDATOR_VERSION:
        pytest.fail(f"{prefix} holds gltf-validator {installed}, not {GLTF_VALIDATOR_VERSION}")
    return prefix


def run_gltf_validator(prefix: Path, files) -> list[dict]:
    """The glTF-Validator's JSON report of each file (scripts/gltf_validate.mjs), in order."""
    files = [str(f) for f in files]
    r = subprocess.run(["node", str(ROOT / "scripts" / "gltf_validate.mjs"), *files], capture_output=True,
                       text=True, timeout=600, env={**os.environ, "GLTF_VALIDATOR_MODULES": str(prefix)})
    assert r.returncode == 0, r.stderr
    reports = json.loads(r.stdout)
    assert len(reports) == len(files) and all(rep["validatorVersion"] == GLTF_VALIDATOR_VERSION for rep in reports)
    return reports


@pytest.fixture(scope="session")
def gltf_validator():
    """``validate(files) -> [report]``: the Khronos glTF-Validator's report of each file."""
    prefix = gltf_validator_prefix()
    return lambda files: run_gltf_validator(prefix, files)
