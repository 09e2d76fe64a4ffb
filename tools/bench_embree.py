#!/usr/bin/env python3
"""Benchmark: lumel's CPU occlusion rate against Embree 4's on the same mesh and rays.

Runs `cargo run --release --example bench_occlusion` (which samples the rays a bake would
trace, writes mesh.bin / rays.bin / lumel.bin and times lumel on 1 and all threads), then
traces the same rays with Embree's rtcOccluded1 through embreex, on 1 thread and on as many
threads as lumel used (the Python loop is in embreex's C code, which releases the GIL).
Checks agreement and prints both rates and their ratios, measured in this one run: REPEAT
rounds, each one lumel pass (every thread count and mode once) followed by one Embree pass, and
the best of the rounds for each — interleaved, so a slow spell of this noisy machine falls on
both tools alike.

    pip install embreex numpy
    python3 tools/bench_embree.py [SCENE] [--lights RIG] [--rays 2000000] [--bvh slow] [--json]
"""
import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

try:
    from embreex import rtcore_scene, mesh_construction
except ImportError:
    sys.exit("bench_embree: needs embreex (pip install embreex numpy)")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ZDM2 = os.path.join(ROOT, "..", "shared", "scenes", "zdm2")


def embree_occluded(scene, rays, threads):
    """Occlusion flags for every ray, traced in `threads` contiguous chunks."""
    org = np.ascontiguousarray(rays[:, 0:3])
    dirs = np.ascontiguousarray(rays[:, 3:6])
    tmax = np.ascontiguousarray(rays[:, 6])
    bounds = np.linspace(0, len(rays), threads + 1).astype(int)

    def run(k):
        a, b = bounds[k], bounds[k + 1]
        # run() returns, for OCCLUDED, the geometry id per ray: -1 where nothing occludes.
        out = scene.run(org[a:b], dirs[a:b], dists=tmax[a:b], query="OCCLUDED")
        return np.asarray(out)

    with ThreadPoolExecutor(threads) as pool:
        parts = list(pool.map(run, range(threads)))
    return np.concatenate(parts)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default=os.path.join(ZDM2, "zdm2.glb"))
    ap.add_argument("--lights", default=None)
    ap.add_argument("--rays", type=int, default=2_000_000)
    ap.add_argument("--point-lights", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--bvh", default=None, choices=["fastest", "fast", "medium", "slow"],
                    help="lumel's BVH build preset (default: the normal quality's)")
    ap.add_argument("-o", "--out", default=os.path.join(ROOT, "target", "bench_occlusion"))
    ap.add_argument("--json", action="store_true", help="print the result as JSON only")
    args = ap.parse_args()
    lights = args.lights
    if lights is None and args.scene.endswith("zdm2.glb"):
        lights = os.path.join(ZDM2, "zdm2_lights.json")

    cmd = ["cargo", "run", "--quiet", "--release", "--example", "bench_occlusion", "--",
           args.scene, "-o", args.out, "--rays", str(args.rays),
           "--point-lights", str(args.point_lights), "--repeat", "1"]
    if lights:
        cmd += ["--lights", lights]
    if args.bvh:
        cmd += ["--bvh", args.bvh]

    def lumel_pass():
        return json.loads(subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True,
                                         text=True).stdout)

    lumel = lumel_pass()
    tris = np.fromfile(os.path.join(args.out, "mesh.bin"), dtype="<f4").reshape(-1, 3, 3)
    rays = np.fromfile(os.path.join(args.out, "rays.bin"), dtype="<f4").reshape(-1, 7)
    ours = np.fromfile(os.path.join(args.out, "lumel.bin"), dtype=np.uint8).astype(bool)
    t = time.perf_counter()
    scene = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(scene, tris.astype(np.float32))
    # The first query commits the scene (BVH build): time it apart from tracing.
    scene.run(rays[:1, 0:3].copy(), rays[:1, 3:6].copy(), dists=rays[:1, 6].copy(),
              query="OCCLUDED")
    build_s = time.perf_counter() - t

    thread_counts = sorted({1, max(r["threads"] for r in lumel["lumel"])})
    best = {n: float("inf") for n in thread_counts}
    theirs = None
    for round_ in range(args.repeat):
        if round_ > 0:
            # The same rays (sampled deterministically); keep each rate's best.
            again = lumel_pass()
            for r, a in zip(lumel["lumel"], again["lumel"]):
                if a["mrays_per_s"] > r["mrays_per_s"]:
                    r.update(a)
        for threads in thread_counts:
            t = time.perf_counter()
            out = embree_occluded(scene, rays, threads)
            best[threads] = min(best[threads], time.perf_counter() - t)
            theirs = out >= 0
    embree = [{"threads": n, "seconds": best[n], "mrays_per_s": len(rays) / best[n] / 1e6}
              for n in thread_counts]
    agree = float(np.mean(ours == theirs))
    rows = []
    for e in embree:
        mine = {r["mode"]: r["mrays_per_s"] for r in lumel["lumel"] if r["threads"] == e["threads"]}
        rows.append({"threads": e["threads"],
                     "lumel_traversal_mrays_per_s": mine["traversal"],
                     "lumel_shadow_cache_mrays_per_s": mine["shadow_cache"],
                     "obvhs_cwbvh_mrays_per_s": mine["cwbvh_traversal"],
                     "embree_mrays_per_s": e["mrays_per_s"],
                     "ratio_traversal": mine["traversal"] / e["mrays_per_s"],
                     "ratio_shadow_cache": mine["shadow_cache"] / e["mrays_per_s"]})
    result = {
        "scene": lumel["scene"], "triangles": lumel["triangles"], "rays": lumel["rays"],
        "point_lights": lumel["point_lights"],
        "occluded_fraction_lumel": lumel["occluded_fraction"],
        "occluded_fraction_embree": float(theirs.mean()),
        "agreement": agree,
        "lumel_bvh": lumel["bvh"], "lumel_build_s": lumel["bvh_build_s"],
        "embree_build_s": build_s, "rates": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{result['scene']}: {result['triangles']} triangles, {result['rays']} shadow rays "
              f"to {result['point_lights']} point lights, "
              f"{100 * result['occluded_fraction_embree']:.1f}% occluded")
        print(f"agreement lumel/Embree: {100 * agree:.3f}% of rays "
              f"({int(np.sum(ours != theirs))} of {len(rays)} differ)")
        print("| threads | Embree 4 | lumel, traversal only | lumel, with shadow cache (the bake's path) "
              "| traversal / Embree | shadow cache / Embree | obvhs CWBVH traversal (before) |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['threads']} | {r['embree_mrays_per_s']:.2f} M/s "
                  f"| {r['lumel_traversal_mrays_per_s']:.2f} M/s "
                  f"| {r['lumel_shadow_cache_mrays_per_s']:.2f} M/s "
                  f"| {r['ratio_traversal']:.2f} | {r['ratio_shadow_cache']:.2f} "
                  f"| {r['obvhs_cwbvh_mrays_per_s']:.2f} M/s |")
    if agree <= 0.999:
        sys.exit(f"bench_embree: lumel and Embree agree on only {100 * agree:.3f}% of rays")


if __name__ == "__main__":
    main()
