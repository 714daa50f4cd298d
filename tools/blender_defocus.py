"""Blender's compositor Defocus node on a render pass, headless (bpy 5.0).

Run with a Python that has `bpy` (tools/blender_defocus.sh sets that up):

    python blender_defocus.py RGBA.exr Z.exr OUT.exr --width W --height H \
        --focal-length MM --sensor-width MM --focus-distance M --f-stop N [--max-blur PX] [--blades N]

RGBA.exr holds the colour, Z.exr the planar depth in its R channel (the
wrapper splits a pass with oiiotool). The node reads focus distance, focal
length and sensor from the scene camera, so this script builds that camera.
"""
import argparse
import sys

import bpy


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("rgba")
    ap.add_argument("z")
    ap.add_argument("out")
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--height", type=int, required=True)
    ap.add_argument("--focal-length", type=float, required=True)
    ap.add_argument("--sensor-width", type=float, default=36.0)
    ap.add_argument("--focus-distance", type=float, required=True)
    ap.add_argument("--f-stop", type=float, required=True)
    ap.add_argument("--max-blur", type=float, default=128.0)
    ap.add_argument("--blades", type=int, default=0)
    a = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"  # nothing to render: the compositor does the work
    scene.render.resolution_x, scene.render.resolution_y = a.width, a.height
    scene.render.resolution_percentage = 100
    cam_data = bpy.data.cameras.new("cam")
    cam_data.lens = a.focal_length
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = a.sensor_width
    cam_data.dof.use_dof = True
    cam_data.dof.focus_distance = a.focus_distance
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam

    ng = bpy.data.node_groups.new("defocus", "CompositorNodeTree")
    scene.compositing_node_group = ng
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    img = ng.nodes.new("CompositorNodeImage")
    img.image = bpy.data.images.load(a.rgba)
    zimg = ng.nodes.new("CompositorNodeImage")
    zimg.image = bpy.data.images.load(a.z)
    sep = ng.nodes.new("CompositorNodeSeparateColor")
    d = ng.nodes.new("CompositorNodeDefocus")
    d.use_zbuffer = True  # Z is real depth, not a blur amount
    d.f_stop = a.f_stop
    d.blur_max = a.max_blur
    d.scene = scene
    if a.blades >= 3:
        shapes = {3: "TRIANGLE", 4: "SQUARE", 5: "PENTAGON", 6: "HEXAGON", 7: "HEPTAGON", 8: "OCTAGON"}
        d.bokeh = shapes.get(a.blades, "CIRCLE")
    out = ng.nodes.new("NodeGroupOutput")
    ng.links.new(img.outputs["Image"], d.inputs["Image"])
    ng.links.new(zimg.outputs["Image"], sep.inputs[0])
    ng.links.new(sep.outputs[0], d.inputs["Z"])
    ng.links.new(d.outputs["Image"], out.inputs[0])

    s = scene.render.image_settings
    s.file_format = "OPEN_EXR"
    s.color_depth = "32"
    scene.view_settings.view_transform = "Standard"  # keep linear values
    scene.render.filepath = a.out
    bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    main()
