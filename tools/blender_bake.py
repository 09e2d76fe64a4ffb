"""Bake direct diffuse irradiance with Blender Cycles into a level's TEXCOORD_1 layout.

Run by tools/bench_blender.py inside Blender (3.4 here):

    blender --background --factory-startup --python tools/blender_bake.py -- \
        LEVEL.glb LIGHTS.json SIZE SAMPLES OUT PAGES

LEVEL is lumel's re-exported level (its TEXCOORD_1 is the lightmap layout) with each
lightmapped primitive's material renamed lumel_page_P for its page P (bench_blender.py does
that); each page bakes into its own SIZE² image, saved as OUT_P.npy. LIGHTS a
JSON list of point lights {position (glTF world, Y up), color, intensity (cd)}. The lights are
made here, not taken from the importer, so their units are exact: a point light of I candela
is a Cycles point light of power 4π·I/683 W, and the DIFFUSE bake with the DIRECT pass and no
colour then stores E/(683·π), E in lux (E = I·cos θ/d²): a 1 W light 1 m above a plane
gives 1/(4π²), checked here.

Set up as Cycles needs for a fair direct-light bake (each pitfall was seen here): a black world
(the factory world is grey); lights of radius 0 (the importer's default is 0.25 m); light
threshold 0 (the default 0.01 cuts glTF-scale lights); no denoiser (Debian's build has none and
writes zeros); max bounces 0 (direct light needs none); metallic 0 on every material (a metallic
surface has no diffuse lobe); only meshes selected. Prints one JSON line: the bake call's time.
"""
import json
import math
import sys
import time

import bpy
import numpy

# Blender 3.4's glTF importer uses numpy.bool, which numpy 1.24 (Debian's) removed.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

argv = sys.argv[sys.argv.index("--") + 1:]
level, lights_path, size, samples, out = argv[0], argv[1], int(argv[2]), int(argv[3]), argv[4]
pages = int(argv[5])

t_import = time.perf_counter()
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=level)
scene = bpy.context.scene
for obj in list(scene.objects):
    if obj.type in {"LIGHT", "CAMERA"}:
        bpy.data.objects.remove(obj, do_unlink=True)

for i, l in enumerate(json.load(open(lights_path))):
    data = bpy.data.lights.new(f"light{i}", type="POINT")
    data.energy = 4.0 * math.pi * l["intensity"] / 683.0
    data.color = l.get("color", [1.0, 1.0, 1.0])
    data.shadow_soft_size = 0.0
    obj = bpy.data.objects.new(f"light{i}", data)
    x, y, z = l["position"]
    obj.location = (x, -z, y)  # glTF Y-up → Blender Z-up, as the importer converts
    scene.collection.objects.link(obj)

world = bpy.data.worlds.new("black")
world.use_nodes = False
world.color = (0.0, 0.0, 0.0)
scene.world = world

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
scene.cycles.use_denoising = False
scene.cycles.light_sampling_threshold = 0.0
scene.cycles.max_bounces = 0
scene.render.bake.margin = 0

images = [bpy.data.images.new(f"lightmap{p}", size, size, alpha=True, float_buffer=True)
          for p in range(pages)]
# Meshes with a lightmap layout bake; the others stay as occluders.
meshes = [o for o in scene.objects if o.type == "MESH" and len(o.data.uv_layers) >= 2]
for obj in meshes:
    obj.data.uv_layers.active_index = 1
    obj.data.uv_layers[1].active_render = True
for mat in bpy.data.materials:
    if not mat.name.startswith("lumel_page_"):
        continue
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    for n in nodes:
        if n.type == "BSDF_PRINCIPLED":
            n.inputs["Metallic"].default_value = 0.0
    node = nodes.new("ShaderNodeTexImage")
    node.image = images[int(mat.name[len("lumel_page_"):].split(".")[0])]
    nodes.active = node

bpy.ops.object.select_all(action="DESELECT")
for obj in meshes:
    obj.select_set(True)
bpy.context.view_layer.objects.active = meshes[0]
setup_s = time.perf_counter() - t_import

t = time.perf_counter()
bpy.ops.object.bake(type="DIFFUSE", pass_filter={"DIRECT"}, use_clear=True, margin=0)
bake_s = time.perf_counter() - t

# The pixels themselves, as float32 rows from the bottom: image.save() would pass them through
# the display transform (sRGB-encoded EXR, seen here).
for p, image in enumerate(images):
    px = numpy.empty(size * size * 4, dtype=numpy.float32)
    image.pixels.foreach_get(px)
    numpy.save(f"{out}_{p}.npy", px.reshape(size, size, 4))
print("LUMEL_BENCH " + json.dumps({"bake_s": bake_s, "setup_s": setup_s, "meshes": len(meshes)}))
