"""The scanned head in the browser against EEVEE (issue 26, item 3), and the README's picture of the viewer.

    .venv/bpy-5.2/bin/python -m evaluation.web_head [--size 192] [--picture docs/web_viewer.png]

The sphere's comparison of tests/test_web.py on the head (tests/tools/web_scene.py, subject "head": the
demo's head with its albedo and normal map, baked, one sun of strength 3 with and without the box's shadow,
a uniform world 0.05, the exported camera): EEVEE 5.2's frames against web/check.html's (SkinMaterial in
headless Chromium, an RGBA32F target, no output transform, no MSAA) at ``--size``^2, over the head's pixels
less a 1 px rim.  Prints the table in 8-bit levels of linear radiance and exits 1 when a bound of the issue
fails (diffuse mean <= 1, p99 <= 4; specular mean <= 2; the shadow case outside a 3 px band around its
edges as the diffuse one; the band's own figures reported), and the sphere's two breaks on the head
(reported only: see print_table's note).

``--picture``: EEVEE's frame of the specular case at ``--picture-size`` beside the viewer page's canvas
(web/viewer.html: the same file, camera and sun, its sRGB output and MSAA), one PNG.

A command, not a test of the suite: the head's bake and three EEVEE frames take about 35 s on the 2-core
machine before the browser starts.  The head must be in $SKIN_SHADING_ASSETS (or ../shared/assets).
"""

from __future__ import annotations

import argparse
import base64
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from evaluation import web_compare


def _srgb(linear):
    linear = np.clip(linear, 0.0, 1.0)
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)


def _viewer_url(scene, model):
    """viewer.html on ``model`` with the key light where the scene's sun is (the viewer's azimuth and
    elevation: towards the light = (sin a cos e, sin e, cos a cos e) in glTF's axes), no shadow."""
    x, y, z = scene["sun"]["direction"]
    norm = math.sqrt(x * x + y * y + z * z)
    elevation = math.degrees(math.asin(y / norm))
    azimuth = math.degrees(math.atan2(x, z))
    return f"viewer.html?model={model}&azimuth={azimuth:.4f}&elevation={elevation:.4f}&shadow=0"


def _picture(out: Path, screenshot_png: bytes, path: Path):
    """EEVEE's picture (linear, Standard view: sRGB encoded here) | a 4 px gap | the viewer's canvas."""
    import bpy

    from skin_shading.blender import render

    left = _srgb(np.load(out / "eevee_picture.npy")[..., :3].astype(np.float64))
    shot = out / "viewer_canvas.png"
    shot.write_bytes(screenshot_png)
    image = bpy.data.images.load(str(shot))
    image.colorspace_settings.is_data = True  # the canvas's bytes as they are (already sRGB)
    width, height = image.size
    right = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(right)
    bpy.data.images.remove(image)
    right = right.reshape(height, width, 4)[..., :3]
    if right.shape != left.shape:
        raise RuntimeError(f"the viewer's canvas is {width} x {height}, EEVEE's picture {left.shape[1]} x {left.shape[0]}")
    gap = np.full((height, 4, 3), 0.13)
    render.save_png(np.concatenate([left, gap, right], axis=1), path, srgb=False)


def run(size: int = 192, bake_size: int = 256, picture: Path | None = None, picture_size: int = 384,
        assets: Path | None = None, work: Path | None = None) -> dict:
    from evaluation import demo_scene

    reason = web_compare.browser_missing()
    if reason:
        raise RuntimeError(reason)
    assets = Path(assets or demo_scene.assets_dir())
    if not (assets / "LeePerrySmith.glb").is_file():
        raise FileNotFoundError(f"the scanned head is not at {assets}: set SKIN_SHADING_ASSETS")
    work = Path(work or tempfile.mkdtemp(prefix="skin_web_head_"))
    out = work / "scene"
    start = time.perf_counter()
    scene = web_compare.make_scene(out, "head", size=size, bake_size=bake_size, assets=str(assets),
                                   **({"picture_size": picture_size} if picture else {}))
    scene_s = time.perf_counter() - start
    # The look pinned: the head at a small --size is near the level of detail's 96 px, and EEVEE's is the
    # pre-integrated material whatever its size.  Then the sphere's two breaks (the LUT as saturate(N.L),
    # red reading the detailed normal), to show the comparison sees them on the head too.
    jobs = [web_compare.case_job(scene, name, look="PRE_INTEGRATED") for name in ("diffuse", "specular", "shadow")]
    jobs += [web_compare.case_job(scene, "diffuse", look="PRE_INTEGRATED", debugBreak=name)
             for name in ("lut", "red_detailed")]
    if picture:
        jobs.append({"visit": _viewer_url(scene, "/out/scene.glb"), "viewport": [picture_size, picture_size],
                     "screenshot": True})
    with web_compare.Server(work / "root", out) as server:
        start = time.perf_counter()
        answer = web_compare.drive(server.url, jobs, work / "drive")
        browser_s = time.perf_counter() - start
    names = ("diffuse", "specular", "shadow", "break_lut", "break_red")
    frames = dict(zip(names, (web_compare.frame(r) for r in answer["results"][:5])))
    rows = web_compare.compare_cases(out, frames)
    diffuse = np.load(out / "eevee_diffuse.npy").astype(np.float64)
    for name in ("break_lut", "break_red"):
        rows[name] = web_compare.stats(frames[name][0], diffuse, frames[name][1])
    if picture:
        _picture(out, base64.b64decode(answer["results"][5]["screenshot"]), Path(picture))
    return {"rows": rows, "notes": answer["results"][0]["notes"], "renderer": answer["info"]["renderer"],
            "blender": scene["blender"], "size": size, "scene_s": scene_s, "browser_s": browser_s,
            "head_share": float(np.mean(frames["diffuse"][1]))}


def print_table(result):
    rows = result["rows"]
    print(f"The head, {result['size']}^2, EEVEE {result['blender']} against SkinMaterial in Chromium "
          f"({result['renderer']}); |d| in 8-bit levels of linear radiance over the head's pixels less a 1 px rim "
          f"({result['head_share']:.0%} of the frame)")
    print("| case | mean | p99 | max | pixels |")
    print("|---|---|---|---|---|")
    for key, label in (("diffuse", "diffuse only"), ("specular", "with specular"),
                       ("shadow_outside", "with the box's shadow, outside a 3 px band around its edges"),
                       ("shadow_band", "the band itself"), ("break_lut", "break: the LUT replaced by saturate(N·L)"),
                       ("break_red", "break: red reads the detailed normal")):
        r = rows[key]
        print(f"| {label} | {r['mean']:.3f} | {r['p99']:.2f} | {r['max']:.2f} | {r['pixels']} |")
    print(f"shadowed pixels on the head: EEVEE {rows['shadow_pixels']['eevee']}, "
          f"browser {rows['shadow_pixels']['browser']}")
    if result["notes"]:
        print("page notes:", *result["notes"], sep="\n  ")
    print(f"took: scene (bake, export, EEVEE frames) {result['scene_s']:.1f} s, browser {result['browser_s']:.1f} s")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.web_head", description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", type=int, default=192, help="frame size (pixels, square), default 192")
    parser.add_argument("--bake-size", type=int, default=256, help="the head's bake (texels), default 256")
    parser.add_argument("--picture", type=Path, help="write EEVEE's frame beside the viewer's here (PNG)")
    parser.add_argument("--picture-size", type=int, default=384, help="each half of the picture, default 384")
    parser.add_argument("--assets", type=Path, help="the head's folder (default $SKIN_SHADING_ASSETS)")
    parser.add_argument("--work", type=Path, help="keep the frames and the export here (default a temp dir)")
    args = parser.parse_args(argv)
    try:
        result = run(args.size, args.bake_size, args.picture, args.picture_size, args.assets, args.work)
    except (RuntimeError, FileNotFoundError) as ex:
        print(f"web_head: {ex}", file=sys.stderr)
        return 2
    print_table(result)
    failed = web_compare.failures(result["rows"])
    for name in ("break_lut", "break_red"):
        # Reported, not a failure: at the head's curvature and 192^2 both breaks stay within the bounds
        # (measured); the sphere of tests/test_web.py is where the comparison must see them.
        r = result["rows"][name]
        if r["mean"] <= 1.0 and r["p99"] <= 4.0:
            print(f"note: {name} is within the diffuse bounds here (mean {r['mean']:.3f}, p99 {r['p99']:.2f})")
    for line in failed:
        print("bound failed:", line)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
