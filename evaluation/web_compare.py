"""The browser comparison's machinery, shared by tests/test_web.py and the commands evaluation.web_head and
evaluation.web_cost: the scene (tests/tools/web_scene.py in a subprocess: EEVEE's frames and the export),
an HTTP server over web/ and the scene's folder, web/drive.mjs (puppeteer-core driving headless Chromium),
and the statistics of |browser - EEVEE| in 8-bit levels of linear radiance.

Needs node, web/node_modules (``npm ci`` in web/) and Chromium (/usr/bin/chromium or $SKIN_CHROMIUM);
:func:`browser_missing` says which is missing.  Runs under a bpy Python (the scene script imports bpy).
"""

from __future__ import annotations

import base64
import functools
import http.server
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
WEB = REPO / "web"
CHROMIUM = Path(os.environ.get("SKIN_CHROMIUM") or "/usr/bin/chromium")
#: One 8-bit level of linear radiance: the unit of the issue's tolerances.
LEVEL = 1.0 / 255.0


def browser_missing() -> str | None:
    """Why the browser comparison cannot run here (node, web/node_modules, Chromium), or None."""
    if shutil.which("node") is None:
        return "node is not installed: the browser test drives Chromium through puppeteer-core (node)"
    if not (WEB / "node_modules" / "puppeteer-core").is_dir() or not (WEB / "node_modules" / "three").is_dir():
        return "web/node_modules is missing: run `npm ci` in web/ (./run setup does)"
    if not CHROMIUM.exists():
        return f"Chromium not found at {CHROMIUM}: apt-get install chromium (.ci/run does), or set SKIN_CHROMIUM"
    return None


def make_scene(out: Path, subject: str = "sphere", timeout: float = 900, **options) -> dict:
    """Runs web_scene.py for ``subject`` into ``out`` (options: size, bake_size, assets, picture_size);
    returns its scene.json.  RuntimeError with the script's output when it wrote none."""
    args = {"repo": str(REPO), "out": str(out), "subject": subject, **options}
    result = subprocess.run([sys.executable, str(REPO / "tests" / "tools" / "web_scene.py"), json.dumps(args)],
                            capture_output=True, text=True, timeout=timeout)
    if not (out / "scene.json").is_file():
        raise RuntimeError("web_scene.py wrote no scene.json:\n" + result.stdout[-3000:] + result.stderr[-3000:])
    return json.loads((out / "scene.json").read_text())


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


class Server:
    """An HTTP server on 127.0.0.1 over ``root`` holding web/ (a link to the repository's) and out/ (a link
    to ``out``).  A context manager; ``url`` is its address."""

    def __init__(self, root: Path, out: Path):
        root.mkdir(parents=True, exist_ok=True)
        for name, target in (("web", WEB), ("out", out)):
            if not (root / name).exists():
                (root / name).symlink_to(target)
        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                                       functools.partial(_Quiet, directory=str(root)))
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"

    def __enter__(self):
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def __exit__(self, *exc):
        self._server.shutdown()
        self._server.server_close()


def drive(url: str, jobs: list, work: Path, timeout: float = 300) -> dict:
    """Runs ``jobs`` (web/drive.mjs's) on web/check.html at the server ``url`` in one browser session.
    Returns {results, info, messages}; RuntimeError on a page error, a shader error or a failed job."""
    work.mkdir(parents=True, exist_ok=True)
    job_path, out_path = work / "jobs.json", work / "answer.json"
    job_path.write_text(json.dumps(jobs))
    run = subprocess.run(["node", str(WEB / "drive.mjs"), f"{url}/web/check.html", str(job_path), str(out_path)],
                         capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, "SKIN_CHROMIUM": str(CHROMIUM)})
    answer = json.loads(out_path.read_text()) if out_path.is_file() else {"error": run.stderr, "messages": []}
    if "error" in answer:
        raise RuntimeError(f"drive.mjs: {answer['error']}\n" + "\n".join(answer["messages"][-20:]))
    errors = [m for m in answer["messages"] if "Shader Error" in m or m.startswith("pageerror")]
    if errors:
        raise RuntimeError("page errors:\n" + "\n".join(errors))
    return answer


def case_job(scene: dict, name: str, model: str = "/out/scene.glb", **extra) -> dict:
    """renderCase of scene.json's case ``name`` (its controls, the sun with or without its shadow)."""
    case = scene["cases"][name]
    return {"call": "renderCase", "args": {
        "model": model, "size": scene["size"], "world": scene["world"], "controls": case["controls"],
        "sun": {**scene["sun"], "shadow": case["shadow"]}, **extra}}


def floats(text: str, shape) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=np.float32).reshape(shape)


def shrink(mask, pixels):
    out = mask.copy()
    for dy in range(-pixels, pixels + 1):
        for dx in range(-pixels, pixels + 1):
            out &= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def grow(mask, pixels):
    out = mask.copy()
    for dy in range(-pixels, pixels + 1):
        for dx in range(-pixels, pixels + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def frame(result):
    """(linear RGB float64, the skin's mask shrunk by 1 px) of a renderCase result; rows from the bottom.
    The 1 px: silhouette pixels show the world in one renderer and the skin in the other wherever the
    rasterisers' coverage rules disagree."""
    n = result["size"]
    color = floats(result["color"], (n, n, 4))[..., :3].astype(np.float64)
    mask = floats(result["mask"], (n, n, 4))[..., 0] > 0.5
    return color, shrink(mask, 1)


def stats(browser, eevee, where) -> dict:
    """mean, p99 and max of |browser - EEVEE| over ``where``, in 8-bit levels; the pixel count."""
    diff = np.abs(browser - eevee[..., :3])[where]
    return {"mean": float(diff.mean()) / LEVEL, "p99": float(np.percentile(diff, 99)) / LEVEL,
            "max": float(diff.max()) / LEVEL, "pixels": int(where.sum())}


def shadowed(lit, dark):
    """Pixels a shadow darkens: by more than a tenth of the sun's share there (the world gives 0.05)."""
    return (lit - dark).max(axis=-1) > 0.1 * np.maximum(lit.max(axis=-1) - 0.05, 1e-6)


def shadow_band(eevee_lit, eevee_dark, browser_lit, browser_dark, pixels: int = 3):
    """(EEVEE's shadow, the browser's, the band of ``pixels`` around either one's edges)."""
    in_eevee = shadowed(eevee_lit[..., :3], eevee_dark[..., :3])
    in_browser = shadowed(browser_lit, browser_dark)
    edges = (grow(in_eevee, 1) & ~shrink(in_eevee, 1)) | (grow(in_browser, 1) & ~shrink(in_browser, 1))
    return in_eevee, in_browser, grow(edges, pixels)


def compare_cases(out: Path, frames: dict) -> dict:
    """The three cases' statistics against EEVEE's frames in ``out`` (eevee_<case>.npy): ``frames`` maps
    "diffuse", "specular", "shadow" to (colour, mask) from :func:`frame`.  The shadow case outside the
    3 px band and the band itself; and the two shadows' pixel counts on the skin."""
    eevee = {name: np.load(out / f"eevee_{name}.npy").astype(np.float64) for name in ("diffuse", "specular", "shadow")}
    rows = {name: stats(frames[name][0], eevee[name], frames[name][1]) for name in ("diffuse", "specular")}
    color, mask = frames["shadow"]
    in_eevee, in_browser, band = shadow_band(eevee["diffuse"], eevee["shadow"], frames["diffuse"][0], color)
    rows["shadow_outside"] = stats(color, eevee["shadow"], mask & ~band)
    rows["shadow_band"] = stats(color, eevee["shadow"], mask & band)
    rows["shadow_pixels"] = {"eevee": int((in_eevee & mask).sum()), "browser": int((in_browser & mask).sum())}
    return rows


#: The issue's bounds (8-bit levels): diffuse mean and p99, specular mean, the shadow outside its band.
BOUNDS = {"diffuse": {"mean": 1.0, "p99": 4.0}, "specular": {"mean": 2.0}, "shadow_outside": {"mean": 1.0, "p99": 4.0}}


def failures(rows: dict) -> list[str]:
    return [f"{case} {key} {rows[case][key]:.3f} > {bound:g}" for case, limits in BOUNDS.items()
            for key, bound in limits.items() if rows[case][key] > bound]
