"""Build and render a scene that :mod:`render.cycles_scene` described, in Blender's Cycles.

Run by a Python that has Blender's ``bpy`` 4.5 (not fxgen's: it imports nothing of fxgen)::

    python render/cycles_blender.py SCENE_DIR JOBS_JSON

``SCENE_DIR`` holds ``scene.json`` and ``arrays.npz``; ``JOBS_JSON`` is ``{"threads": n,
"jobs": [{"spp", "seed", "out"}, ...]}``. Each job renders the scene at its spp and seed to an
OpenEXR file (linear RGBA, 32-bit float, scene-referred Rec.709 primaries as Mitsuba's ``rgb``
variants) and its render wall time goes to ``SCENE_DIR/times.json``. The scene is built once;
with persistent data its BVH and kernels are kept between the renders, so a job's time is
Cycles' path tracing (plus the little it takes to start a render), as ``mi.render``'s is
Mitsuba's.

Settings: CPU, ``threads`` threads, no denoising, no adaptive sampling, no clamping, no glossy
blur, caustics on, the box pixel filter of width 1, Cycles' default sampling pattern and light
tree, bounces as the scene says.

Materials: each Mitsuba BSDF dict becomes a node tree (``principled`` -> Principled BSDF at
the IOR of its ``specular`` (``cycles_ior``), ``blendbsdf`` -> Mix Shader, ``dielectric`` -> Glass,
``roughdielectric`` -> Glass with roughness sqrt(alpha), ``diffuse`` -> Diffuse, ``normalmap``
-> Normal Map into every BSDF below it, ``hair`` -> Principled Hair (Chiang) by melanin,
``mesh_attribute`` -> Attribute, ``bitmap`` -> Image Texture, linear); ``homogeneous`` media ->
Volume Absorption plus Volume Scatter.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

# run as a script, this file's folder (fxgen's render/) is first on the path: Blender's own
# ``cycles`` add-on must not meet fxgen's modules there
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import bpy
import numpy as np


def _clear() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


class Materials:
    def __init__(self, arrays):
        self.arrays = arrays
        self.images: dict[str, bpy.types.Image] = {}

    def image(self, key: str):
        if key not in self.images:
            data = np.asarray(self.arrays[key], dtype=np.float32)
            if data.ndim == 2:
                data = data[..., None]
            h, w, c = data.shape
            rgba = np.ones((h, w, 4), np.float32)
            rgba[..., :3] = data[..., :3] if c >= 3 else data[..., :1]
            img = bpy.data.images.new(key, w, h, alpha=True, float_buffer=True)
            img.colorspace_settings.name = "Non-Color"
            img.pixels.foreach_set(rgba.ravel())
            img.pack()
            self.images[key] = img
        return self.images[key]

    # --- textures: an output socket (colour or float) ----------------------------------------
    def texture(self, nt, d, *, uv_map: str = "UVMap"):
        kind = d["type"] if isinstance(d, dict) else None
        if kind is None:
            return float(d) if not isinstance(d, list) else tuple(d)
        if kind == "rgb":
            v = d["value"]
            return tuple(v) if isinstance(v, list) else (float(v),) * 3
        if kind == "mesh_attribute":
            node = nt.nodes.new("ShaderNodeAttribute")
            node.attribute_type = "GEOMETRY"
            node.attribute_name = d["name"]
            out = node.outputs["Color"]
            scale = float(d.get("scale", 1.0))
            if scale != 1.0:
                mul = nt.nodes.new("ShaderNodeVectorMath")
                mul.operation = "SCALE"
                nt.links.new(out, mul.inputs[0])
                mul.inputs["Scale"].default_value = scale
                out = mul.outputs["Vector"]
            return out
        if kind == "bitmap":
            node = nt.nodes.new("ShaderNodeTexImage")
            wrap = {"repeat": "REPEAT", "clamp": "EXTEND", "mirror": "MIRROR"}[
                d.get("wrap_mode", "repeat")]
            node.image = self.image(d["data"]["array"])
            node.extension = wrap
            node.interpolation = {"nearest": "Closest"}.get(d.get("filter_type", "bilinear"),
                                                              "Linear")
            uv = nt.nodes.new("ShaderNodeUVMap")
            uv.uv_map = uv_map
            nt.links.new(uv.outputs["UV"], node.inputs["Vector"])
            return node.outputs["Color"]
        raise ValueError(f"texture type {kind!r} is not translated")

    @staticmethod
    def _set(nt, socket, value) -> None:
        if isinstance(value, bpy.types.NodeSocket):
            nt.links.new(value, socket)
        elif isinstance(value, tuple):
            if socket.type == "VALUE":
                socket.default_value = float(value[0])
            else:
                socket.default_value = (*value[:3], 1.0)[:len(socket.default_value)]
        else:
            if socket.type in ("RGBA", "VECTOR"):
                socket.default_value = (value, value, value, 1.0)[:len(socket.default_value)]
            else:
                socket.default_value = value

    # --- BSDFs: a shader socket -------------------------------------------------------------
    def bsdf(self, nt, d, normal=None):
        kind = d["type"]
        if kind == "principled":
            n = nt.nodes.new("ShaderNodeBsdfPrincipled")
            self._set(nt, n.inputs["Base Color"], self.texture(nt, d.get("base_color", 0.5)))
            self._set(nt, n.inputs["Roughness"], self.texture(nt, d.get("roughness", 0.5)))
            self._set(nt, n.inputs["Metallic"], self.texture(nt, d.get("metallic", 0.0)))
            n.inputs["IOR"].default_value = d["cycles_ior"]
            n.inputs["Specular IOR Level"].default_value = 0.5
            n.subsurface_method = "BURLEY"
            n.inputs["Subsurface Weight"].default_value = 0.0
            if normal is not None:
                nt.links.new(normal, n.inputs["Normal"])
            return n.outputs[0]
        if kind == "diffuse":
            n = nt.nodes.new("ShaderNodeBsdfDiffuse")
            self._set(nt, n.inputs["Color"], self.texture(nt, d.get("reflectance", 0.5)))
            if normal is not None:
                nt.links.new(normal, n.inputs["Normal"])
            return n.outputs[0]
        if kind in ("dielectric", "roughdielectric", "thindielectric"):
            ior = float(d.get("int_ior", 1.5046)) / float(d.get("ext_ior", 1.000277))
            if kind == "thindielectric":
                # a sheet: reflects as the interface does and passes the rest unbent
                f = nt.nodes.new("ShaderNodeFresnel")
                f.inputs["IOR"].default_value = ior
                mix = nt.nodes.new("ShaderNodeMixShader")
                t = nt.nodes.new("ShaderNodeBsdfTransparent")
                g = nt.nodes.new("ShaderNodeBsdfGlossy")
                g.inputs["Roughness"].default_value = 0.0
                nt.links.new(f.outputs[0], mix.inputs[0])
                nt.links.new(t.outputs[0], mix.inputs[1])
                nt.links.new(g.outputs[0], mix.inputs[2])
                return mix.outputs[0]
            n = nt.nodes.new("ShaderNodeBsdfGlass")
            n.distribution = "GGX"
            alpha = float(d.get("alpha", 0.0)) if kind == "roughdielectric" else 0.0
            n.inputs["Roughness"].default_value = math.sqrt(alpha)
            n.inputs["IOR"].default_value = ior
            if normal is not None:
                nt.links.new(normal, n.inputs["Normal"])
            return n.outputs[0]
        if kind == "null":
            return nt.nodes.new("ShaderNodeBsdfTransparent").outputs[0]
        if kind == "blendbsdf":
            mix = nt.nodes.new("ShaderNodeMixShader")
            w = self.texture(nt, d["weight"])
            if isinstance(w, bpy.types.NodeSocket) and w.type in ("RGBA", "VECTOR"):
                bw = nt.nodes.new("ShaderNodeRGBToBW")  # one channel: Mitsuba's float texture
                nt.links.new(w, bw.inputs[0])
                w = bw.outputs[0]
            self._set(nt, mix.inputs[0], w if not isinstance(w, tuple) else w[0])
            nt.links.new(self.bsdf(nt, d["bsdf_0"], normal), mix.inputs[1])
            nt.links.new(self.bsdf(nt, d["bsdf_1"], normal), mix.inputs[2])
            return mix.outputs[0]
        if kind == "normalmap":
            nm = nt.nodes.new("ShaderNodeNormalMap")
            nm.space = "TANGENT"
            nm.uv_map = "UVMap"
            nt.links.new(self.texture(nt, d["normalmap"]), nm.inputs["Color"])
            return self.bsdf(nt, d["bsdf"], nm.outputs["Normal"])
        if kind == "hair":
            n = nt.nodes.new("ShaderNodeBsdfHairPrincipled")
            n.model = "CHIANG"
            n.parametrization = "MELANIN"
            n.inputs["Melanin"].default_value = d["cycles_melanin"]
            n.inputs["Melanin Redness"].default_value = d["cycles_melanin_redness"]
            n.inputs["Tint"].default_value = (1.0, 1.0, 1.0, 1.0)
            n.inputs["Roughness"].default_value = float(d.get("longitudinal_roughness", 0.3))
            n.inputs["Radial Roughness"].default_value = float(d.get("azimuthal_roughness", 0.3))
            n.inputs["Coat"].default_value = 0.0
            n.inputs["IOR"].default_value = float(d.get("eta", 1.55))
            n.inputs["Offset"].default_value = math.radians(float(d.get("alpha", 2.0)))
            n.inputs["Random Roughness"].default_value = 0.0
            n.inputs["Random Color"].default_value = 0.0
            return n.outputs[0]
        raise ValueError(f"BSDF type {kind!r} is not translated")

    def volume(self, nt, d):
        if d["type"] != "homogeneous":
            raise ValueError(f"medium type {d['type']!r} is not translated")
        scale = float(d.get("scale", 1.0))
        st = np.asarray(d["sigma_t"]["value"], float) * scale
        alb = np.asarray(d["albedo"]["value"], float)
        sa, ss = st * (1.0 - alb), st * alb
        add = nt.nodes.new("ShaderNodeAddShader")
        a = nt.nodes.new("ShaderNodeVolumeAbsorption")
        da = float(sa.max())
        a.inputs["Density"].default_value = da
        a.inputs["Color"].default_value = (*(1.0 - sa / da if da > 0 else np.ones(3)), 1.0)
        s = nt.nodes.new("ShaderNodeVolumeScatter")
        ds = float(ss.max())
        s.inputs["Density"].default_value = ds
        s.inputs["Color"].default_value = (*(ss / ds if ds > 0 else np.zeros(3)), 1.0)
        s.inputs["Anisotropy"].default_value = 0.0
        nt.links.new(a.outputs[0], add.inputs[0])
        nt.links.new(s.outputs[0], add.inputs[1])
        return add.outputs[0]

    def material(self, name: str, bsdf: dict, interior=None, *, see_through=False,
                 shadow_ior=1.333):
        mat = bpy.data.materials.new(name)
        mat.use_nodes = True
        nt = mat.node_tree
        nt.nodes.clear()
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        out.target = "CYCLES"
        surface = self.bsdf(nt, bsdf)
        if see_through:
            # tearpath's shadow rays: through, weighted by 1 - F at the water IOR
            lp = nt.nodes.new("ShaderNodeLightPath")
            fr = nt.nodes.new("ShaderNodeFresnel")
            fr.inputs["IOR"].default_value = shadow_ior
            inv = nt.nodes.new("ShaderNodeMath")
            inv.operation = "SUBTRACT"
            inv.inputs[0].default_value = 1.0
            nt.links.new(fr.outputs[0], inv.inputs[1])
            tr = nt.nodes.new("ShaderNodeBsdfTransparent")
            comb = nt.nodes.new("ShaderNodeCombineColor")
            for i in range(3):
                nt.links.new(inv.outputs[0], comb.inputs[i])
            nt.links.new(comb.outputs[0], tr.inputs["Color"])
            mix = nt.nodes.new("ShaderNodeMixShader")
            nt.links.new(lp.outputs["Is Shadow Ray"], mix.inputs[0])
            nt.links.new(surface, mix.inputs[1])
            nt.links.new(tr.outputs[0], mix.inputs[2])
            surface = mix.outputs[0]
        nt.links.new(surface, out.inputs["Surface"])
        if interior is not None:
            nt.links.new(self.volume(nt, interior), out.inputs["Volume"])
        return mat


def _mesh(m: dict, arrays, mats: Materials, scene: dict):
    v = np.asarray(arrays[m["vertices"]], np.float32)
    f = np.asarray(arrays[m["faces"]], np.int32)
    me = bpy.data.meshes.new(m["name"])
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(f.size)
    me.loops.foreach_set("vertex_index", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    me.polygons.foreach_set("loop_total", np.full(len(f), 3, np.int32))
    me.update()
    if m["uv"] is not None:
        uv = np.asarray(arrays[m["uv"]], np.float32)
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[f.ravel()].ravel())
    for name, key in m["attributes"].items():
        a = np.asarray(arrays[key], np.float32)
        if a.ndim == 1 or a.shape[1] == 1:
            att = me.attributes.new(name, "FLOAT", "POINT")
            att.data.foreach_set("value", a.ravel())
        else:
            att = me.attributes.new(name, "FLOAT_VECTOR", "POINT")
            att.data.foreach_set("vector", a[:, :3].ravel())
    if m["normals"] is not None:
        me.polygons.foreach_set("use_smooth", np.ones(len(f), bool))
        n = np.asarray(arrays[m["normals"]], np.float32)
        me.normals_split_custom_set_from_vertices(n.reshape(-1, 3).tolist())
    me.validate(clean_customdata=False)
    integ = scene["integrator"]
    me.materials.append(mats.material(
        m["name"], m["bsdf"], m["interior"],
        see_through=bool(m["see_through"] and integ["see_through_shadows"]),
        shadow_ior=integ["shadow_ior"]))
    ob = bpy.data.objects.new(m["name"], me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _curves(c: dict, arrays, mats: Materials):
    pts = np.asarray(arrays[c["points"]], np.float32)
    keys = np.asarray(arrays[c["keys"]], np.int32)
    hc = bpy.data.hair_curves.new(c["name"])
    hc.add_curves(keys.tolist())
    hc.position_data.foreach_set("vector", pts[:, :3].ravel())
    rad = hc.attributes.get("radius") or hc.attributes.new("radius", "FLOAT", "POINT")
    rad.data.foreach_set("value", pts[:, 3].ravel())
    hc.set_types(type="CATMULL_ROM")
    hc.materials.append(mats.material(c["name"], c["bsdf"]))
    ob = bpy.data.objects.new(c["name"], hc)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _world(w):
    world = bpy.data.worlds.new("world")
    bpy.context.scene.world = world
    world.use_nodes = True
    nt = world.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputWorld")
    bg = nt.nodes.new("ShaderNodeBackground")
    nt.links.new(bg.outputs[0], out.inputs["Surface"])
    if w is None:
        bg.inputs["Color"].default_value = (0, 0, 0, 1)
        return
    if w["type"] == "constant":
        bg.inputs["Color"].default_value = (*w["color"], 1.0)
        bg.inputs["Strength"].default_value = 1.0
        return
    # environment map: Blender's equirectangular lookup of (d.z, d.x, d.y) is Mitsuba's of d
    tc = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(w["filename"])
    env.image.colorspace_settings.name = "Linear Rec.709"
    nt.links.new(tc.outputs["Generated"], sep.inputs[0])
    nt.links.new(sep.outputs["Z"], comb.inputs["X"])
    nt.links.new(sep.outputs["X"], comb.inputs["Y"])
    nt.links.new(sep.outputs["Y"], comb.inputs["Z"])
    nt.links.new(comb.outputs[0], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    bg.inputs["Strength"].default_value = float(w["scale"])


def build(scene_dir: Path, threads: int) -> None:
    scene = json.loads((scene_dir / "scene.json").read_text())
    arrays = np.load(scene_dir / "arrays.npz")
    _clear()
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    cy = sc.cycles
    cy.device = "CPU"
    sc.render.threads_mode = "FIXED"
    sc.render.threads = int(threads)
    sc.render.resolution_x = scene["film"]["width"]
    sc.render.resolution_y = scene["film"]["height"]
    sc.render.resolution_percentage = 100
    sc.render.film_transparent = bool(scene["film"]["transparent"])
    sc.render.use_persistent_data = True
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    cy.pixel_filter_type = "BOX"
    cy.filter_width = 1.0
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    cy.blur_glossy = 0.0
    cy.caustics_reflective = True
    cy.caustics_refractive = True
    cy.use_light_tree = True
    b = max(0, int(scene["integrator"]["max_bounces"]))
    cy.max_bounces = b
    cy.diffuse_bounces = cy.glossy_bounces = cy.transmission_bounces = b
    cy.volume_bounces = b
    cy.transparent_max_bounces = max(b, 8)
    sc.cycles_curves.shape = "THICK"
    sc.view_settings.view_transform = "Standard"
    sc.view_settings.look = "None"
    sc.view_settings.exposure = 0.0
    sc.view_settings.gamma = 1.0
    st = sc.render.image_settings
    st.file_format = "OPEN_EXR"
    st.color_depth = "32"
    st.color_mode = "RGBA"
    st.exr_codec = "ZIP"

    cam = scene["camera"]
    cd = bpy.data.cameras.new("camera")
    cd.sensor_fit = cam["sensor_fit"]
    cd.angle = math.radians(cam["fov_deg"])
    cd.clip_start, cd.clip_end = cam["clip"]
    co = bpy.data.objects.new("camera", cd)
    sc.collection.objects.link(co)
    from mathutils import Matrix

    co.matrix_world = Matrix(cam["matrix"])
    sc.camera = co
    for light in scene["lights"]:
        ld = bpy.data.lights.new(light["name"], "AREA")
        ld.shape = "RECTANGLE"
        ld.size, ld.size_y = light["size"]
        ld.energy = light["energy_w"]
        ld.color = light["color"]
        ld.use_shadow = True
        lo = bpy.data.objects.new(light["name"], ld)
        lo.matrix_world = Matrix(light["matrix"])
        lo.visible_camera = False
        sc.collection.objects.link(lo)
    _world(scene["world"])
    mats = Materials(arrays)
    for m in scene["meshes"]:
        _mesh(m, arrays, mats, scene)
    for c in scene["curves"]:
        _curves(c, arrays, mats)


#: Cycles settings a job may change from :func:`build`'s (Blender's own defaults are 0 and 10
#: for the clamps, 1 for the glossy blur: they lower noise by losing energy).
JOB_OPTIONS = ("sample_clamp_direct", "sample_clamp_indirect", "blur_glossy", "sampling_pattern",
               "use_light_tree", "max_bounces", "diffuse_bounces", "glossy_bounces",
               "transmission_bounces", "caustics_refractive", "caustics_reflective")


def main(argv) -> int:
    scene_dir, jobs_file = Path(argv[1]), Path(argv[2])
    spec = json.loads(jobs_file.read_text())
    build(scene_dir, spec["threads"])
    sc = bpy.context.scene
    times = []
    for job in spec["jobs"]:
        sc.cycles.samples = int(job["spp"])
        sc.cycles.seed = int(job["seed"])
        for key, value in job.get("cycles", {}).items():  # e.g. Blender's default clamping
            if key not in JOB_OPTIONS:
                raise ValueError(f"{jobs_file}: job option {key!r} is not one of "
                                 f"{', '.join(JOB_OPTIONS)}")
            setattr(sc.cycles, key, value)
        # with persistent data a changed seed reaches Cycles only through a scene update
        # (without one, two seeds rendered the same pixels)
        sc.update_tag()
        bpy.context.view_layer.update()
        t0 = time.perf_counter()
        bpy.ops.render.render(write_still=False)
        seconds = time.perf_counter() - t0
        bpy.data.images["Render Result"].save_render(str(job["out"]), scene=sc)
        times.append({**job, "seconds": seconds})
        print(f"cycles: {job['spp']} spp, seed {job['seed']}: {seconds:.2f} s", flush=True)
    (scene_dir / "times.json").write_text(json.dumps(times, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
