#!/usr/bin/env bash
# Benchmark: peak resident memory of a bake, measured by /usr/bin/time -v (GNU time; Debian's
# `time` package). Default: metal_rough_spheres_notex (1.04 M triangles) at 2048² pages on the
# CPU backend, with a sun and ambient; goal < 4 GB. The first run includes xatlas (minutes on a
# 1M-triangle level of distinct meshes; seconds on this one, whose 98 identical spheres are
# charted once: unwrap/instanced.rs); later runs take the unwrap from its cache (STEM.unwrap.bin
# in OUT), and validity from its own (STEM.validity.bin) unless the samples changed.
#
#     tools/bench_memory.sh [SCENE] [OUT] [extra lumel bake flags...]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
scene="${1:-$root/../shared/scenes/metal_rough_spheres_notex/MetalRoughSpheresNoTextures.gltf}"
out="${2:-$root/target/bench_memory}"
shift $(( $# > 2 ? 2 : $# ))
command -v /usr/bin/time >/dev/null || { echo "bench_memory: needs GNU time (apt-get install time)" >&2; exit 2; }
cargo build --release --quiet --bin lumel --manifest-path "$root/Cargo.toml"
mkdir -p "$out"
rig="$out/rig.json"
# A sun and ambient: scale-free, so any level gets shadow rays (the memory is in the samples,
# the BVH and the pages, not in the lights).
cat > "$rig" <<'JSON'
{"ambient": [0.05, 0.05, 0.05],
 "lights": [{"type": "directional", "direction": [0.3, -1.0, -0.5], "intensity": 3.0}]}
JSON
log="$out/time.txt"
/usr/bin/time -v -o "$log" "$root/target/release/lumel" bake "$scene" --lights "$rig" -o "$out" \
    --backend cpu --page-size 2048 --force --json -q "$@" > "$out/report.json"
rss_kb=$(awk -F': ' '/Maximum resident set size/ {print $2}' "$log")
wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$log")
python3 - "$out/report.json" "$rss_kb" "$wall" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
r = r[0] if isinstance(r, list) else r
rss = int(sys.argv[2]) / 1024 / 1024
t = r["timings_s"]
print(f"{r['input']['path']}: {r['stats']['triangles']} triangles, {len(r['pages'])} pages of "
      f"{r['settings']['page_size']}², {r['stats']['texels']} texels, {r['stats']['shadow_rays']} shadow rays")
print("stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
print(f"unwrap from cache: {r['unwrap_cached']}; validity from cache: {r.get('validity_cached')}; "
      f"wall {sys.argv[3]}")
print(f"peak RSS: {rss:.2f} GB (goal < 4 GB: {'met' if rss < 4 else 'NOT met'})")
PY
