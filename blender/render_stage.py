"""A render stage for batch pictures of bodies: camera framed on given bounds, three-point
lighting, a ground plane, one mesh object swapped per step, PNG out; and MP4 encoding of a
picture sequence through Blender's FFmpeg output (the sequencer). bpy side only; what to render
comes from :mod:`latenthuman.core.model.interpolation`."""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from ..core.io.files import atomic_path
from ..core.model.interpolation import ENGINES
from .bodies import fill_mesh, same_topology, skin_material


class Stage:
    def __init__(self, engine: str, width: int, height: int, samples: int, lo: np.ndarray, hi: np.ndarray,
                 antialiasing: str = "fxaa") -> None:
        bpy.ops.wm.read_homefile(use_empty=True)
        self.scene = scene = bpy.context.scene
        scene.render.engine = ENGINES[engine]
        scene.render.resolution_x, scene.render.resolution_y = width, height
        scene.render.resolution_percentage = 100
        scene.render.image_settings.file_format = "PNG"
        scene.render.image_settings.color_mode = "RGBA"
        scene.render.film_transparent = False
        scene.view_settings.view_transform = "AgX"
        world = bpy.data.worlds.new("stage")
        world.color = (0.05, 0.05, 0.06)
        scene.world = world
        if engine == "cycles":
            scene.cycles.device = "CPU"
            scene.cycles.samples = samples
            scene.cycles.seed = 0
            scene.cycles.use_denoising = False
            scene.cycles.max_bounces = 4
        elif engine == "eevee":
            scene.eevee.taa_render_samples = samples
        else:
            shading = scene.display.shading
            shading.light = "STUDIO"
            shading.color_type = "MATERIAL"
            shading.show_shadows = True
            shading.show_cavity = True
            scene.display.render_aa = antialiasing.upper()
            # world-space cavity is sampled per pass: one pass (FXAA) takes more samples, at no visible cost
            scene.display.matcap_ssao_samples = 64 if antialiasing == "fxaa" else 16
        self.material = skin_material("skin")
        self._ground(lo)
        self._camera(lo, hi, width / height)
        self._lights(lo, hi)
        self.body = None

    #: half the ground plane's side (metres)
    GROUND = 30.0

    def _ground(self, lo: np.ndarray) -> None:
        me = bpy.data.meshes.new("ground")
        s = self.GROUND
        me.from_pydata([(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [], [(0, 1, 2, 3)])
        mat = bpy.data.materials.new("ground")
        mat.diffuse_color = (0.55, 0.55, 0.57, 1.0)
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF")
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (0.55, 0.55, 0.57, 1.0)
        me.materials.append(mat)
        obj = bpy.data.objects.new("ground", me)
        obj.location = (0.0, 0.0, float(lo[2]))
        self.scene.collection.objects.link(obj)

    def _camera(self, lo: np.ndarray, hi: np.ndarray, aspect: float) -> None:
        """A 50 mm camera in front, 15 degrees to the side and a little above, far enough for
        the bounds of every step to fit both fields of view with a small margin."""
        cam_data = bpy.data.cameras.new("camera")
        cam_data.lens = 50.0
        cam_data.sensor_fit = "AUTO"
        cam = bpy.data.objects.new("camera", cam_data)
        self.scene.collection.objects.link(cam)
        centre = Vector(((lo + hi) / 2).tolist())
        half = (hi - lo) / 2
        t = math.tan(cam_data.angle / 2)  # the lens angle spans the wider side (sensor fit AUTO)
        t_h, t_v = (t, t / aspect) if aspect >= 1 else (t * aspect, t)
        az, el = math.radians(15.0), math.radians(8.0)
        across = abs(half[0] * math.cos(az)) + abs(half[1] * math.sin(az))  # the box seen from the camera
        depth = abs(half[0] * math.sin(az)) + abs(half[1] * math.cos(az))
        dist = max(across / t_h, half[2] / t_v) * 1.08 + depth
        offset = Vector((math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el))) * dist
        cam.location = centre + offset
        cam.rotation_euler = (-offset).to_track_quat("-Z", "Y").to_euler()
        # the whole ground inside the far plane: Workbench's shadow volumes clipped by it darkened the body
        # wherever the sky was behind it (above the horizon)
        cam_data.clip_end = dist + float(np.linalg.norm(centre[:2])) + 1.5 * self.GROUND  # > the farthest corner
        self.scene.camera = cam

    def _lights(self, lo: np.ndarray, hi: np.ndarray) -> None:
        centre = Vector(((lo + hi) / 2).tolist())
        size = float(np.linalg.norm(hi - lo))
        for name, direction, energy in (("key", (-1.0, -1.2, 1.1), 120.0), ("fill", (1.3, -1.0, 0.4), 40.0),
                                        ("rim", (0.3, 1.5, 1.2), 90.0)):
            light = bpy.data.lights.new(name, "AREA")
            light.energy = energy * (size * 1.6 / 3.0) ** 2  # watts for a light 3 m away, by the inverse square
            light.size = size * 0.5
            obj = bpy.data.objects.new(name, light)
            d = Vector(direction).normalized() * size * 1.6
            obj.location = centre + d
            obj.rotation_euler = (-d).to_track_quat("-Z", "Y").to_euler()
            self.scene.collection.objects.link(obj)

    def show(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """This step's body: the last step's mesh moved when it has the same triangles (the body
        template), else replaced."""
        if self.body is not None and same_topology(self.body.data, vertices, faces):
            me = self.body.data
            me.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).reshape(-1))
            me.update()
            return
        if self.body is not None:
            old = self.body.data
            bpy.data.objects.remove(self.body)
            bpy.data.meshes.remove(old)
        me = bpy.data.meshes.new("body")
        fill_mesh(me, vertices, faces)
        me.materials.append(self.material)
        me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), dtype=bool))
        self.body = bpy.data.objects.new("body", me)
        self.scene.collection.objects.link(self.body)

    def render(self, path: Path) -> None:
        """Render to ``path`` (written under a temporary name and renamed: never half a PNG)."""
        with atomic_path(path, keep_suffix=True) as tmp:
            self.scene.render.filepath = str(tmp)
            bpy.ops.render.render(write_still=True)


def encode_mp4(pictures: list[Path], fps: int, out: Path, width: int, height: int) -> None:
    """The pictures, in order, as an H.264 MP4 through Blender's FFmpeg output (the sequencer)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.fps, scene.render.fps_base = fps, 1.0
    editor = scene.sequence_editor_create()
    strip = editor.strips.new_image(name="steps", filepath=str(pictures[0]), channel=1, frame_start=1)
    for p in pictures[1:]:
        strip.elements.append(p.name)
    scene.frame_start, scene.frame_end = 1, len(pictures)
    settings = scene.render.image_settings
    settings.media_type = "VIDEO"
    settings.file_format = "FFMPEG"
    scene.render.ffmpeg.format = "MPEG4"
    scene.render.ffmpeg.codec = "H264"
    scene.render.ffmpeg.constant_rate_factor = "HIGH"
    with atomic_path(out, keep_suffix=True) as tmp:
        scene.render.filepath = str(tmp)
        scene.render.use_file_extension = False
        bpy.ops.render.render(animation=True)
