#!/usr/bin/env python3
"""Benchmark: lumel's bake time and error against Blender Cycles', same layout, same lights.

For each level (scenes/room.gltf; zdm2 with its light rig, ambient left out since Cycles'
DIRECT pass has none): picks the texel density that gives about 0.6·SIZE² texels, bakes a reference
with lumel (`--quality reference`: 64 samples per texel, exact point lights), bakes with lumel at
1, 4 and 16 samples per texel (cold: a fresh output folder, everything computed; layout: the
unwrap from its cache — the layout given, as it is to Blender — and everything else computed,
the same work Blender does; warm: a re-bake of the unchanged level into the same folder, as after
a lights edit — the unwrap and texel validity from their caches), and bakes with Blender 3.4
Cycles into the same TEXCOORD_1 layout
(tools/blender_bake.py) at SAMPLES samples (rounded up to a multiple of the light count: Cycles
samples one light per sample). Error is the RMSE against the reference over the texels both
cover, relative to the reference's mean. Times are whole processes (wall clock), measured in
this one run: each lumel setting (cold, layout and warm) and Blender run REPEAT times, interleaved
round by round, and the median is reported; Blender's bake call is printed too.

    apt-get install blender python3-numpy; pip install OpenEXR numpy
    python3 tools/bench_blender.py [--size 1024] [--samples 16] [--scenes room zdm2]
                                   [--repeat 3] [--json]
"""
import argparse
import json
import math
import os
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

try:
    import OpenEXR
except ImportError:
    sys.exit("bench_blender: needs OpenEXR (pip install OpenEXR numpy)")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(ROOT, "..", "shared", "scenes")
LUMEL = os.path.join(ROOT, "target", "release", "lumel")


def run(cmd, **kw):
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"bench_blender: {' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return p.stdout, wall


def read_pages(out_dir, stem):
    """Every page of a lumel bake, stacked: (pages·size, size, 4)."""
    pages = []
    while os.path.exists(p := os.path.join(out_dir, f"{stem}_lm{len(pages)}.exr")):
        pages.append(OpenEXR.File(p).channels()["RGBA"].pixels)
    return np.concatenate(pages)


def gltf_point_lights(path):
    """World-space point lights of a glTF whose light nodes are top-level translations."""
    g = json.load(open(path))
    lights = g.get("extensions", {}).get("KHR_lights_punctual", {}).get("lights", [])
    out = []
    for n in g["nodes"]:
        ext = n.get("extensions", {}).get("KHR_lights_punctual")
        if ext is None:
            continue
        if "rotation" in n or "scale" in n or "matrix" in n or any(
                "children" in m and g["nodes"].index(n) in m["children"] for m in g["nodes"]):
            sys.exit(f"{path}: light nodes must be top-level translations for this benchmark")
        l = lights[ext["light"]]
        if l["type"] != "point" or "range" in l:
            sys.exit(f"{path}: only range-less point lights bake the same in both tools")
        out.append({"position": n.get("translation", [0, 0, 0]), "color": l.get("color", [1, 1, 1]),
                    "intensity": l.get("intensity", 1.0)})
    return out


def fit_density(scene, extra, size):
    """The texel density at which the level has about 0.6·size² texels (one page's worth, on
    however many pages xatlas packs them)."""
    out, _ = run([LUMEL, "inspect", scene, "--json", "--page-size", str(size),
                  "--texel-density", "8"] + extra)
    texels = json.loads(out)["counts"]["texels"]
    return 8.0 * math.sqrt(0.6 * size * size / texels)


def read_gltf(path):
    """(JSON, binary chunk or None) of a .gltf or .glb."""
    data = open(path, "rb").read()
    if data[:4] != b"glTF":
        return json.loads(data), None
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    rest = data[20 + n:]
    return doc, (rest[8:8 + struct.unpack_from("<I", rest, 0)[0]] if rest else None)


def write_gltf(path, doc, binary):
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    if binary is None:
        open(path, "wb").write(js)
        return
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    with open(path, "wb") as f:
        f.write(struct.pack("<III", 0x46546C67, 2, total))
        f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        f.write(struct.pack("<II", len(binary), 0x004E4942) + binary)


def page_materials(src, dest_dir):
    """A copy of lumel's re-exported level in which every lightmapped primitive's material is
    `lumel_page_P` for its page P, so Blender can bake each page into its own image."""
    doc, binary = read_gltf(src)
    pages = set()
    for node in doc.get("nodes", []):
        if "mesh" not in node:
            continue
        node_page = node.get("extras", {}).get("lumel", {}).get("lightmap", {}).get("page")
        for prim in doc["meshes"][node["mesh"]]["primitives"]:
            if "TEXCOORD_1" in prim["attributes"]:
                page = prim.get("extras", {}).get("lumel", {}).get("lightmap", {}).get("page", node_page)
                pages.add(page)
                prim["material"] = page
            else:
                prim.pop("material", None)
    pages = sorted(pages)
    if pages != list(range(len(pages))):
        sys.exit(f"{src}: lightmap pages {pages} are not 0..n")
    doc["materials"] = [{"name": f"lumel_page_{p}", "pbrMetallicRoughness": {"metallicFactor": 0.0}}
                        for p in pages]
    for b in doc.get("buffers", []):
        if "uri" in b and not b["uri"].startswith("data:"):
            b["uri"] = os.path.join(os.path.dirname(os.path.abspath(src)), b["uri"])
    dest = os.path.join(dest_dir, "blender_" + os.path.basename(src))
    write_gltf(dest, doc, binary)
    return dest, len(pages)


def lumel_bake(scene, extra, out, d, size, args, fresh):
    if fresh and os.path.exists(out):
        shutil.rmtree(out)
    cmd = [LUMEL, "bake", scene, "-o", out, "--backend", "cpu", "--json", "-q", "--force",
           "--page-size", str(size), "--texel-density", f"{d:.4f}"] + extra + args
    stdout, wall = run(cmd)
    report = json.loads(stdout)
    if isinstance(report, list):
        report = report[0]
    return report, wall


def rel_rmse(img, ref, mask):
    diff = img[..., :3][mask] - ref[..., :3][mask]
    return float(np.sqrt(np.mean(diff ** 2)) / np.mean(ref[..., :3][mask]))


def bench_scene(name, scene, lights_file, size, samples, work, repeat):
    extra = []
    if lights_file:
        rig = json.load(open(lights_file))
        rig.pop("ambient", None)
        path = os.path.join(work, f"{name}_rig.json")
        json.dump(rig, open(path, "w"))
        extra = ["--lights", path]
        lights = [{"position": l["position"], "color": l.get("color", [1, 1, 1]),
                   "intensity": l.get("intensity", 1.0)} for l in rig["lights"]]
        if any(l["type"] != "point" or "range" in l for l in rig["lights"]):
            sys.exit(f"{lights_file}: only range-less point lights bake the same in both tools")
    else:
        lights = gltf_point_lights(scene)
    d = fit_density(scene, extra, size)
    ref_dir = os.path.join(work, f"{name}_ref")
    ref_report, ref_wall = lumel_bake(scene, extra, ref_dir, d, size, ["--quality", "reference"], True)
    stem = os.path.splitext(os.path.basename(scene))[0]
    ref = read_pages(ref_dir, stem)
    covered = ref[..., 3] > 0
    rows = [{"tool": "lumel", "setting": "reference (64 samples/texel)", "wall_s": ref_wall,
             "bake_s": ref_report["timings_s"].get("bake"), "rel_rmse": 0.0}]

    cycles_samples = len(lights) * math.ceil(samples / len(lights))
    lights_json = os.path.join(work, f"{name}_blender_lights.json")
    json.dump(lights, open(lights_json, "w"))
    level = next(os.path.join(ref_dir, f) for f in os.listdir(ref_dir)
                 if f.startswith(stem + ".") and f.endswith((".gltf", ".glb")))
    level, pages = page_materials(level, work)
    if pages * size != ref.shape[0]:
        sys.exit(f"{name}: {pages} lightmapped pages in the level, {ref.shape[0] // size} EXR pages")
    npy = os.path.join(work, f"{name}_blender")
    # Blender embeds the system Python; a pyenv or virtualenv first on PATH would hide
    # Debian's numpy from it.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYENV", "VIRTUAL_ENV", "PYTHON"))}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if ".pyenv" not in p and "venv" not in p)

    def blender_run():
        stdout, wall = run(["blender", "--background", "--factory-startup", "--python",
                            os.path.join(ROOT, "tools", "blender_bake.py"), "--", level,
                            lights_json, str(size), str(cycles_samples), npy, str(pages)], env=env)
        line = next((l for l in stdout.splitlines() if l.startswith("LUMEL_BENCH ")), None)
        if line is None:  # Blender exits 0 when its script fails
            sys.exit(f"bench_blender: Blender's bake of {level} failed:\n{stdout[-3000:]}")
        return json.loads(line[len("LUMEL_BENCH "):]), wall

    # Round by round: each lumel setting cold, layout given, then warm, then Blender, so a slow
    # spell of this machine falls on every tool alike.
    settings = (1, 4, 16)
    walls = {(s, k): [] for s in settings for k in ("cold", "layout", "warm")}
    bwalls, bbake = [], []
    for _ in range(repeat):
        for s in settings:
            out = os.path.join(work, f"{name}_lumel{s}")
            _, cold = lumel_bake(scene, extra, out, d, size, ["--samples", str(s)], True)
            # The layout given and nothing else: validity's cache removed, the unwrap's kept.
            validity = os.path.join(out, f"{stem}.validity.bin")
            if os.path.exists(validity):
                os.remove(validity)
            rep_layout, layout = lumel_bake(scene, extra, out, d, size, ["--samples", str(s)], False)
            if not rep_layout.get("unwrap_cached") or rep_layout.get("validity_cached"):
                sys.exit(f"{name}: the layout-given bake did not reuse the unwrap alone")
            rep_warm, warm = lumel_bake(scene, extra, out, d, size, ["--samples", str(s)], False)
            if not rep_warm.get("unwrap_cached"):
                sys.exit(f"{name}: the second bake did not reuse the unwrap cache")
            if not rep_warm.get("validity_cached"):
                sys.exit(f"{name}: the second bake did not reuse the validity cache")
            walls[(s, "cold")].append(cold)
            walls[(s, "layout")].append(layout)
            walls[(s, "warm")].append((warm, rep_warm))
        info, bwall = blender_run()
        bwalls.append(bwall)
        bbake.append(info["bake_s"])

    lumel_rows = []
    for s in settings:
        out = os.path.join(work, f"{name}_lumel{s}")
        cold = statistics.median(walls[(s, "cold")])
        layout = statistics.median(walls[(s, "layout")])
        warm = statistics.median(w for w, _ in walls[(s, "warm")])
        rep_warm = walls[(s, "warm")][-1][1]
        img = read_pages(out, stem)
        unwrap = f"{stem}.unwrap.bin"
        if open(os.path.join(out, unwrap), "rb").read() != open(os.path.join(ref_dir, unwrap), "rb").read():
            sys.exit(f"{name}: lumel's layout at {s} samples differs from the reference's")
        row = {"tool": "lumel", "setting": f"{s} samples/texel", "wall_s": warm,
               "wall_cold_s": cold, "wall_layout_s": layout, "bake_s": rep_warm["timings_s"].get("bake"),
               "rel_rmse": rel_rmse(img, ref, covered & (img[..., 3] > 0)), "samples": s,
               "timings_s": rep_warm["timings_s"]}
        lumel_rows.append(row)
        rows.append(row)

    # Blender's rows run bottom to top; its values are E/(683·π).
    img = np.concatenate([np.load(f"{npy}_{p}.npy")[::-1] for p in range(pages)])
    img *= np.float32(683.0 * math.pi)
    both = covered & (img[..., 3] > 0)
    blender = {"tool": "Blender 3.4 Cycles", "setting": f"{cycles_samples} samples",
               "wall_s": statistics.median(bwalls), "bake_s": statistics.median(bbake),
               "rel_rmse": rel_rmse(img, ref, both), "coverage": float(both.sum() / covered.sum())}
    rows.append(blender)
    # The fastest lumel bake at no more error than Blender's, and the one at the same samples.
    ok = [r for r in lumel_rows if r["rel_rmse"] <= blender["rel_rmse"]]
    best = min(ok, key=lambda r: r["wall_s"]) if ok else None
    same = next(r for r in lumel_rows if r["samples"] == 16)
    return {
        "level": name, "scene": scene, "texel_density": d, "page_size": size, "pages": pages,
        "texels": int(covered.sum()), "lights": len(lights), "repeat": repeat, "rows": rows,
        "speedup_at_equal_or_lower_error": best and {
            "lumel": best["setting"], "warm": blender["wall_s"] / best["wall_s"],
            "layout": blender["wall_s"] / best["wall_layout_s"],
            "cold": blender["wall_s"] / best["wall_cold_s"]},
        "speedup_at_16_samples": {"warm": blender["wall_s"] / same["wall_s"],
                                  "layout": blender["wall_s"] / same["wall_layout_s"],
                                  "cold": blender["wall_s"] / same["wall_cold_s"]},
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--scenes", nargs="+", default=["room", "zdm2"])
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of each bake; medians are reported (default 3)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if shutil.which("blender") is None:
        sys.exit("bench_blender: needs Blender (apt-get install blender python3-numpy)")
    run(["cargo", "build", "--release", "--quiet", "--bin", "lumel"], cwd=ROOT)
    levels = {
        "room": (os.path.join(ROOT, "scenes", "room.gltf"), None),
        "zdm2": (os.path.join(SHARED, "zdm2", "zdm2.glb"),
                 os.path.join(SHARED, "zdm2", "zdm2_lights.json")),
    }
    results = []
    with tempfile.TemporaryDirectory(prefix="lumel_blender_") as work:
        for name in args.scenes:
            scene, rig = levels[name]
            results.append(bench_scene(name, scene, rig, args.size, args.samples, work,
                                       max(1, args.repeat)))
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for r in results:
        print(f"\n{r['level']}: {r['texels']} texels on {r['pages']} page(s) of {r['page_size']}² "
              f"({r['texel_density']:.2f} texels/m), {r['lights']} point lights; "
              f"median wall of {r['repeat']} runs each")
        print("| tool | setting | wall (s) | bake stage (s) | relative RMSE vs reference |")
        print("|---|---|---:|---:|---:|")
        for row in r["rows"]:
            wall = f"{row['wall_s']:.2f}"
            if "wall_cold_s" in row:
                wall += f" (layout given {row['wall_layout_s']:.2f}, cold {row['wall_cold_s']:.2f})"
            print(f"| {row['tool']} | {row['setting']} | {wall} | {row['bake_s']:.2f} "
                  f"| {row['rel_rmse']:.2e} |")
        s = r["speedup_at_equal_or_lower_error"]
        if s:
            print(f"Blender / lumel wall time at equal or lower error ({s['lumel']}): "
                  f"{s['warm']:.1f}x warm, {s['layout']:.1f}x layout given, {s['cold']:.1f}x cold")
        else:
            print("no lumel setting reached Blender's error")
        s = r["speedup_at_16_samples"]
        print(f"Blender / lumel at 16 samples per texel: {s['warm']:.1f}x warm, "
              f"{s['layout']:.1f}x layout given, {s['cold']:.1f}x cold")


if __name__ == "__main__":
    main()
