# Blender's per-vertex ambient-occlusion bake, the baseline of issue 20's end-to-end aim:
#
#   blender -b --factory-startup -noaudio --python-exit-code 1 \
#       -P scripts/blender-ao-bake.py -- MESH SAMPLES THREADS LMAX_FRACTION [CSV]
#
# Imports MESH (.glb/.gltf, .ply, .obj) into an empty scene with Blender's own importer, and
# bakes Cycles' AO (step ρ: a hit closer than the distance occludes, cosine-weighted hemisphere
# samples) into a point-domain colour attribute of every mesh object, at SAMPLES samples on
# THREADS CPU threads, with the AO distance LMAX_FRACTION × the world-space bounding-box
# diagonal: the settings `scripts/end-to-end` gives `obscurance bake --per-vertex --rho step`.
# Prints one line, `blender-ao: ...`, with the vertex count, the distance, and the seconds spent
# importing and in the bake operator itself (the caller times the whole process). With CSV,
# also writes every vertex's `x,y,z,ao` there, in the file's own axes (Blender's glTF and OBJ
# importers turn Y-up into Z-up; this turns it back), for scripts/compare-blender.
import sys
import time

import bpy
from mathutils import Vector

args = sys.argv[sys.argv.index("--") + 1:]
mesh_path, samples, threads, fraction = args[0], int(args[1]), int(args[2]), float(args[3])
csv_path = args[4] if len(args) > 4 else None

bpy.ops.wm.read_factory_settings(use_empty=True)
t0 = time.perf_counter()
lower = mesh_path.lower()
if lower.endswith((".glb", ".gltf")):
    # Debian 12's Blender 3.4 glTF importer still names `numpy.bool`, which Debian's numpy 1.24
    # removed (the alias was `bool` itself); restore the alias so the importer runs.
    import numpy

    if not hasattr(numpy, "bool"):
        numpy.bool = bool
    bpy.ops.import_scene.gltf(filepath=mesh_path)
elif lower.endswith(".ply"):
    bpy.ops.import_mesh.ply(filepath=mesh_path)
elif lower.endswith(".obj"):
    bpy.ops.wm.obj_import(filepath=mesh_path)
else:
    raise SystemExit(f"blender-ao-bake: {mesh_path}: not a .glb, .gltf, .ply or .obj file")
t_import = time.perf_counter() - t0

scene = bpy.context.scene
meshes = [o for o in scene.objects if o.type == "MESH" and len(o.data.vertices) > 0]
# A glTF mesh used by several nodes imports as one mesh shared by several objects, and Blender
# bakes no colour attribute of a shared mesh (its objects keep the attribute's initial 1.0).
# obscurance bakes every instance, so give each object its own copy.
for o in meshes:
    if o.data.users > 1:
        o.data = o.data.copy()
if not meshes:
    raise SystemExit(f"blender-ao-bake: {mesh_path}: no mesh objects")

# L_max from the world-space bounding box of every vertex, as obscurance measures it.
lo = Vector((float("inf"),) * 3)
hi = Vector((float("-inf"),) * 3)
vertices = 0
triangles = 0
for o in meshes:
    m = o.matrix_world
    for v in o.data.vertices:
        p = m @ v.co
        lo = Vector(map(min, lo, p))
        hi = Vector(map(max, hi, p))
    vertices += len(o.data.vertices)
    # (calc_loop_triangles() crashes Blender 3.4 on the samurai's degenerate faces)
    triangles += sum(len(f.vertices) - 2 for f in o.data.polygons)
distance = fraction * (hi - lo).length

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
# Every sample traced, as obscurance traces them: Cycles' adaptive sampling (on by default)
# would stop a pixel early once its noise is below a threshold, and denoising is not a bake's.
scene.cycles.use_adaptive_sampling = False
scene.cycles.use_denoising = False
scene.render.threads_mode = "FIXED"
scene.render.threads = threads
if scene.world is None:
    scene.world = bpy.data.worlds.new("World")
scene.world.light_settings.distance = distance
scene.render.bake.target = "VERTEX_COLORS"
scene.render.bake.margin = 0

# The samurai's two-index faces import as loose edges, and Blender 3.4's bake crashes on them
# (the cleaning the Blender figures did); they hold no surface, so delete them.
for o in meshes:
    bpy.context.view_layer.objects.active = o
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.delete_loose()
    bpy.ops.object.mode_set(mode="OBJECT")

bpy.ops.object.select_all(action="DESELECT")
for o in meshes:
    # A mesh without its own normals (PLY, OBJ without `vn`) imports flat-shaded; obscurance
    # gives it area-weighted vertex normals, so shade it smooth to bake with those.
    if not o.data.has_custom_normals:
        for p in o.data.polygons:
            p.use_smooth = True
    attr = o.data.color_attributes.new("AO", "FLOAT_COLOR", "POINT")
    o.data.color_attributes.active_color = attr
    o.select_set(True)
bpy.context.view_layer.objects.active = meshes[0]

t0 = time.perf_counter()
result = bpy.ops.object.bake(type="AO", target="VERTEX_COLORS")
t_bake = time.perf_counter() - t0
if result != {"FINISHED"}:
    raise SystemExit(f"blender-ao-bake: {mesh_path}: the bake returned {result}")

# The mean AO over the vertices, a check that the bake did trace (an all-white result would not).
total = 0.0
for o in meshes:
    attr = o.data.color_attributes["AO"]
    total += sum(d.color[0] for d in attr.data)
print(
    f"blender-ao: {len(meshes)} objects, {vertices} vertices, {triangles} triangles, "
    f"distance {distance:.6g}, samples {samples}, threads {threads}, "
    f"import {t_import:.2f} s, bake {t_bake:.2f} s, mean AO {total / vertices:.4f}",
    flush=True,
)

if csv_path:
    t0 = time.perf_counter()
    y_up = lower.endswith((".glb", ".gltf", ".obj"))
    with open(csv_path, "w") as out:
        out.write("x,y,z,ao\n")
        for o in meshes:
            m = o.matrix_world
            for v, d in zip(o.data.vertices, o.data.color_attributes["AO"].data):
                x, y, z = m @ v.co
                if y_up:
                    x, y, z = x, z, -y
                out.write(f"{x!r},{y!r},{z!r},{d.color[0]!r}\n")
    # The caller takes this from the process's time: it is not the bake's.
    print(f"blender-ao-csv: {time.perf_counter() - t0:.2f} s", flush=True)
