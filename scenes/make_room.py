#!/usr/bin/env python3
"""Generate scenes/room.gltf + room.bin: a closed 10 x 3.5 x 8 m room with a pillar, a low wall
and two crates, lit by four white-ish point lights with physical (1/d²) falloff and no range —
lights every renderer models the same way, so `tools/bench_blender.py` can bake it in Blender
too. Run from the repository root; the output is committed."""
import json, struct

from boxes import box_faces

boxes = []
def box(lo, hi):
    boxes.append((lo, hi))

t = 0.25
box((-5 - t, -t, -4 - t), (5 + t, 0, 4 + t))        # floor slab
box((-5 - t, 3.5, -4 - t), (5 + t, 3.5 + t, 4 + t))  # ceiling slab
box((-5 - t, 0, -4 - t), (5 + t, 3.5, -4))          # north wall
box((-5 - t, 0, 4), (5 + t, 3.5, 4 + t))            # south wall
box((-5 - t, 0, -4), (-5, 3.5, 4))                  # west wall
box((5, 0, -4), (5 + t, 3.5, 4))                    # east wall
box((-0.4, 0, -0.4), (0.4, 3.5, 0.4))               # pillar
box((-3.5, 0, 1.5), (-1.0, 1.2, 1.8))               # low wall
box((2.0, 0, -2.5), (3.0, 1.0, -1.5))               # crate
box((2.3, 1.0, -2.2), (2.8, 1.5, -1.7))             # crate on the crate

pos, nrm, idx = [], [], []
for lo, hi in boxes:
    for n, q in box_faces(lo, hi):
        b = len(pos)
        pos += q
        nrm += [n] * 4
        idx += [b, b + 1, b + 2, b, b + 2, b + 3]

binary = bytearray()
for p in pos:
    binary += struct.pack("<3f", *p)
for n in nrm:
    binary += struct.pack("<3f", *n)
for i in idx:
    binary += struct.pack("<I", i)
nv = len(pos)
lights = [
    {"name": "lamp west", "type": "point", "color": [1.0, 0.9, 0.8], "intensity": 30},
    {"name": "lamp east", "type": "point", "color": [0.85, 0.9, 1.0], "intensity": 30},
    {"name": "lamp low", "type": "point", "color": [1.0, 1.0, 1.0], "intensity": 8},
    {"name": "lamp north", "type": "point", "color": [1.0, 0.95, 0.9], "intensity": 15},
]
placements = [(-3.0, 3.0, -1.0), (3.5, 2.8, 1.5), (-1.5, 0.8, 3.0), (0.5, 2.5, -3.2)]
nodes = [{"name": "room", "mesh": 0}]
for i, p in enumerate(placements):
    nodes.append({"name": lights[i]["name"], "translation": list(p),
                  "extensions": {"KHR_lights_punctual": {"light": i}}})
gltf = {
    "asset": {"version": "2.0", "generator": "lumel scenes/make_room.py"},
    "extensionsUsed": ["KHR_lights_punctual"],
    "extensions": {"KHR_lights_punctual": {"lights": lights}},
    "scene": 0,
    "scenes": [{"name": "room", "nodes": list(range(len(nodes)))}],
    "nodes": nodes,
    "meshes": [{"name": "room", "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1}, "indices": 2, "material": 0}]}],
    "materials": [{"name": "plaster", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1], "metallicFactor": 0.0}}],
    "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": nv, "type": "VEC3",
         "min": [min(p[i] for p in pos) for i in range(3)], "max": [max(p[i] for p in pos) for i in range(3)]},
        {"bufferView": 1, "componentType": 5126, "count": nv, "type": "VEC3"},
        {"bufferView": 2, "componentType": 5125, "count": len(idx), "type": "SCALAR"}],
    "bufferViews": [
        {"buffer": 0, "byteOffset": 0, "byteLength": 12 * nv, "target": 34962},
        {"buffer": 0, "byteOffset": 12 * nv, "byteLength": 12 * nv, "target": 34962},
        {"buffer": 0, "byteOffset": 24 * nv, "byteLength": 4 * len(idx), "target": 34963}],
    "buffers": [{"uri": "room.bin", "byteLength": len(binary)}],
}
open("scenes/room.bin", "wb").write(binary)
open("scenes/room.gltf", "w").write(json.dumps(gltf, indent=1))
print(f"scenes/room.gltf: {len(idx) // 3} triangles, {len(lights)} lights")
