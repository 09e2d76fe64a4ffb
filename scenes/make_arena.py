#!/usr/bin/env python3
"""Generate scenes/arena.gltf + arena.bin: a small Q3-style arena — two rooms joined by a
corridor, pillars, a raised platform — lit by coloured point and spot lights with Phong
attenuation extras and an ambient term. Run from the repository root; the output is committed."""
import json, math, struct

from boxes import box_faces

boxes = []  # (min, max, material)
def box(lo, hi, mat=0):
    boxes.append((lo, hi, mat))

# Floors (slabs) and ceilings.
box((-12, -0.2, -8), (-2, 0, 8), 0)      # west room floor
box((2, -0.2, -8), (12, 0, 8), 0)        # east room floor
box((-2, -0.2, -1.5), (2, 0, 1.5), 0)    # corridor floor
# Outer walls of the rooms (0.3 m thick, 4 m high), with corridor openings.
for x0, x1 in ((-12, -2), (2, 12)):
    box((x0, 0, -8.3), (x1, 4, -8), 1)
    box((x0, 0, 8), (x1, 4, 8.3), 1)
box((-12.3, 0, -8.3), (-12, 4, 8.3), 1)
box((12, 0, -8.3), (12.3, 4, 8.3), 1)
for x0, x1 in ((-2.3, -2), (2, 2.3)):
    box((x0, 0, -8), (x1, 4, -1.5), 1)
    box((x0, 0, 1.5), (x1, 4, 8), 1)
# Corridor walls and roof.
box((-2, 0, -1.8), (2, 3, -1.5), 1)
box((-2, 0, 1.5), (2, 3, 1.8), 1)
box((-2, 3, -1.8), (2, 3.2, 1.8), 1)
# Pillars in the west room, a platform and crates in the east room.
for px in (-9, -5):
    for pz in (-4, 4):
        box((px - 0.4, 0, pz - 0.4), (px + 0.4, 4, pz + 0.4), 2)
box((6, 0, -3), (10, 0.8, 3), 2)
box((4, 0, 5), (5.2, 1.2, 6.2), 2)
box((4.2, 1.2, 5.2), (5.0, 2.0, 6.0), 2)

pos, nrm, idx = [], [], []
prims = []
for lo, hi, mat in boxes:
    start_i = len(idx)
    for n, q in box_faces(lo, hi):
        b = len(pos)
        pos += q
        nrm += [n] * 4
        idx += [b, b + 1, b + 2, b, b + 2, b + 3]
    prims.append((mat, start_i, len(idx) - start_i))

# One mesh per material group (walls, floors, props), indices local to the shared vertex array.
binary = bytearray()
views, accessors = [], []
def add(data, fmt, count, type_, target, mn=None, mx=None, ctype=5126):
    while len(binary) % 4:
        binary.append(0)
    off = len(binary)
    for d in data:
        binary.extend(struct.pack(fmt, *d) if isinstance(d, tuple) else struct.pack(fmt, d))
    views.append({"buffer": 0, "byteOffset": off, "byteLength": len(binary) - off, "target": target})
    a = {"bufferView": len(views) - 1, "componentType": ctype, "count": count, "type": type_}
    if mn is not None:
        a["min"], a["max"] = mn, mx
    accessors.append(a)
    return len(accessors) - 1

pa = add(pos, "<3f", len(pos), "VEC3", 34962,
         [min(p[i] for p in pos) for i in range(3)], [max(p[i] for p in pos) for i in range(3)])
na = add(nrm, "<3f", len(nrm), "VEC3", 34962)
meshes = []
names = ["floors", "walls", "props"]
for mat in range(3):
    ii = []
    for m, s, n in prims:
        if m == mat:
            ii += idx[s:s + n]
    ia = add(ii, "<I", len(ii), "SCALAR", 34963, ctype=5125)
    meshes.append({"name": names[mat], "primitives": [{"attributes": {"POSITION": pa, "NORMAL": na}, "indices": ia, "material": mat}]})

materials = [
    {"name": "stone floor", "pbrMetallicRoughness": {"baseColorFactor": [0.6, 0.58, 0.55, 1]}, "extras": {"lumel": {"ka": 1.0, "kd": 0.9}}},
    {"name": "brick wall", "pbrMetallicRoughness": {"baseColorFactor": [0.55, 0.4, 0.35, 1]}, "extras": {"lumel": {"ka": 0.8, "kd": [0.9, 0.85, 0.8]}}},
    {"name": "metal props", "pbrMetallicRoughness": {"baseColorFactor": [0.4, 0.45, 0.5, 1]}, "extras": {"lumel": {"ka": 0.6, "kd": 0.7}}},
]
lights = [
    {"name": "west torch red", "type": "point", "color": [1.0, 0.35, 0.2], "intensity": 60, "range": 12,
     "extras": {"lumel": {"attenuation": [1.0, 0.09, 0.032]}}},
    {"name": "west torch amber", "type": "point", "color": [1.0, 0.7, 0.3], "intensity": 60, "range": 12,
     "extras": {"lumel": {"attenuation": [1.0, 0.09, 0.032]}}},
    {"name": "corridor lamp", "type": "point", "color": [0.9, 0.95, 1.0], "intensity": 25, "range": 6},
    {"name": "east spot blue", "type": "spot", "color": [0.3, 0.5, 1.0], "intensity": 400,
     "spot": {"innerConeAngle": 0.35, "outerConeAngle": 0.6}, "extras": {"lumel": {"radius": 0.15}}},
    {"name": "east spot green", "type": "spot", "color": [0.4, 1.0, 0.5], "intensity": 300,
     "spot": {"innerConeAngle": 0.25, "outerConeAngle": 0.5}},
    {"name": "east fill", "type": "point", "color": [1.0, 0.95, 0.9], "intensity": 80, "range": 14},
]
def look(d):
    # Quaternion rotating -Z onto unit d.
    d = [x / math.sqrt(sum(y * y for y in d)) for x in d]
    a = (0, 0, -1)
    cx = (a[1] * d[2] - a[2] * d[1], a[2] * d[0] - a[0] * d[2], a[0] * d[1] - a[1] * d[0])
    w = 1 + sum(a[i] * d[i] for i in range(3))
    n = math.sqrt(w * w + sum(c * c for c in cx))
    return [cx[0] / n, cx[1] / n, cx[2] / n, w / n]
nodes = [{"name": n["name"], "mesh": i} for i, n in enumerate(meshes)]
placements = [((-10, 3, 0), None), ((-7, 3, -6), None), ((0, 2.6, 0), None),
              ((8, 3.8, -2), look((0, -1, 0.35))), ((8, 3.8, 2), look((-0.3, -1, -0.2))), ((5, 3.5, 0), None)]
for i, (p, q) in enumerate(placements):
    n = {"name": lights[i]["name"], "translation": list(p), "extensions": {"KHR_lights_punctual": {"light": i}}}
    if q:
        n["rotation"] = q
    nodes.append(n)
gltf = {
    "asset": {"version": "2.0", "generator": "lumel scenes/make_arena.py"},
    "extensionsUsed": ["KHR_lights_punctual"],
    "extensions": {"KHR_lights_punctual": {"lights": lights}},
    "scene": 0,
    "scenes": [{"name": "arena", "nodes": list(range(len(nodes))),
                "extras": {"lumel": {"ambient": [0.02, 0.02, 0.025], "texel_density": 16}}}],
    "nodes": nodes, "meshes": meshes, "materials": materials,
    "accessors": accessors, "bufferViews": views,
    "buffers": [{"uri": "arena.bin", "byteLength": len(binary)}],
}
open("scenes/arena.bin", "wb").write(binary)
open("scenes/arena.gltf", "w").write(json.dumps(gltf, indent=1))
print(f"scenes/arena.gltf: {len(idx) // 3} triangles, {len(lights)} lights")
