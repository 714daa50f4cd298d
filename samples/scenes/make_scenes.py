#!/usr/bin/env python3
"""Writes the sample scenes of samples/scenes/ (docs/scene-format.md).

Run from anywhere: python3 samples/scenes/make_scenes.py.  The scenes are
committed; this script says how their numbers were chosen.  Point lights are
small emissive spheres placed so that their pinhole image is centred on a
pixel centre with a radius of 1.46 px: the 3x3 pixels it touches then all
have their centres inside it (the diagonal ones at 1.414 px; the next ring
starts at 1.5 px), so the pinhole pass's depth (one ray through the pixel
centre) is the light's depth in every pixel that carries its colour, and
`bokeh render` can spread all of the light's energy with the right radius.
(At 1.3 px the diagonal pixels would carry light with the depth of whatever
is behind it.)
"""
import json
import math
import os
import struct
import zlib

HERE = os.path.dirname(os.path.abspath(__file__))


def camera(res, f, n, focus, sensor=36.0, pos=(0, 0, 0), look=(0, 0, -1), up=(0, 1, 0)):
    return {"resolution": list(res), "focal_length_mm": f, "sensor_width_mm": sensor, "f_stop": n,
            "focus_distance": focus, "position": list(pos), "look_at": list(look), "up": list(up), "units": "m"}


def fx_px(cam):
    """Pinhole focal length in pixels: the sensor sits at v = f S / (S - f)."""
    S = cam["focus_distance"] * 1000.0
    f = cam["focal_length_mm"]
    v = f * S / (S - f)
    return v * cam["resolution"][0] / cam["sensor_width_mm"]


def radius_px(cam, z):
    """Signed sprite radius (px) of model.md section 1."""
    f = cam["focal_length_mm"]
    A = f / cam["f_stop"]
    S = cam["focus_distance"] * 1000.0
    zz = z * 1000.0
    c = A * f * (zz - S) / (zz * (S - f))
    return 0.5 * c * cam["resolution"][0] / cam["sensor_width_mm"]


def world_of_pixel(cam, px, py, z):
    """World point at planar depth z (m) on the pinhole ray through image position (px, py).
    The sample cameras sit at the origin looking down -z with +y up (right = +x)."""
    assert cam["position"] == [0, 0, 0] and cam["look_at"] == [0, 0, -1] and cam["up"] == [0, 1, 0]
    w, h = cam["resolution"]
    fx = fx_px(cam)
    return [(px - 0.5 * w) / fx * z, -(py - 0.5 * h) / fx * z, -z]


def point_light(cam, ix, iy, z, rgb, r_img=1.46):
    """A small emissive sphere centred on pixel (ix, iy) at depth z, pinhole image radius r_img px."""
    c = world_of_pixel(cam, ix + 0.5, iy + 0.5, z)
    return {"type": "sphere", "center": [round(v, 9) for v in c], "radius": round(r_img * z / fx_px(cam), 9),
            "material": {"emission": rgb}}


def write_png(path, w, h, pixels):
    """8-bit RGB PNG, no dependencies. pixels: rows of (r, g, b) tuples."""
    raw = b"".join(b"\x00" + bytes(c for p in row for c in p) for row in pixels)
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")
    with open(path, "wb") as f:
        f.write(png)


def poster_texture(path):
    """A 64x64 test card: four coloured quadrants, a ring and a white cross."""
    n = 64
    rows = []
    for y in range(n):
        row = []
        for x in range(n):
            q = (x >= n // 2) + 2 * (y >= n // 2)
            col = [(220, 60, 40), (40, 160, 70), (40, 80, 200), (230, 200, 40)][q]
            r = math.hypot(x + 0.5 - n / 2, y + 0.5 - n / 2)
            if 18 <= r < 22:
                col = (20, 20, 20)
            if abs(x + 0.5 - n / 2) < 1.5 or abs(y + 0.5 - n / 2) < 1.5:
                col = (245, 245, 245)
            row.append(col)
        rows.append(row)
    write_png(path, n, n, rows)


def save(name, scene):
    with open(os.path.join(HERE, name), "w") as f:
        json.dump(scene, f, indent=2)
        f.write("\n")


def scene1():
    # 100 mm f/1.8 at 2 m: R = 9.75 px (z - 2) / z; a 5-blade aperture (vertex
    # up) shows the far sprites as-is and the near ones point-mirrored.
    cam = camera((240, 160), 100, 1.8, 2.0)
    lights = [  # (pixel x, y, depth m, rgb): R = -9.8, -5.9, -2.4 px in front; +2.8, +4.9, +7.3, +9.1 px behind
        (30, 50, 1.0, [60, 60, 60]), (90, 50, 1.25, [40, 25, 12]), (150, 50, 1.6, [8, 14, 20]),
        (210, 50, 2.8, [12, 20, 8]), (30, 115, 4.0, [30, 30, 45]), (90, 115, 8.0, [70, 50, 30]),
        (150, 115, 30.0, [90, 90, 90]), (210, 115, 2.0, [2, 2, 2]),
    ]
    prims = [point_light(cam, x, y, z, [float(c) * 5 for c in rgb]) for x, y, z, rgb in lights]
    save("01_point_lights.json", {
        "comment": "Point lights on black in front of (1, 1.25, 1.6 m) and behind (2.8, 4, 8, 30 m) the focus "
                   "at 2 m, one in focus. Sprite radii from -9.8 to +9.1 px; nothing is occluded.",
        "camera": cam, "lens": {"name": "five blades", "blades": 5, "rotation_deg": 90, "curvature": 0.1},
        "background": [0, 0, 0], "primitives": prims})


def scene2():
    cam = camera((240, 160), 50, 1.4, 2.5, pos=(0, 0, 0))
    # the camera looks level; the floor 0.4 m below recedes from 1 m to the horizon
    save("02_receding_plane.json", {
        "comment": "A checker floor receding from 1 m to the horizon, focus at 2.5 m: blur grows both ways.",
        "camera": cam, "preset": "ideal", "background": [0.02, 0.03, 0.05],
        "materials": {"floor": {"color": {"checker": {"a": [0.9, 0.9, 0.85], "b": [0.08, 0.08, 0.1], "scale": 0.1}}}},
        "primitives": [{"type": "plane", "point": [0, -0.4, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0],
                        "material": "floor"}]})


def scene3():
    cam = camera((240, 160), 85, 1.8, 4.0)
    save("03_blurred_fg_over_sharp_bg.json", {
        "comment": "A sharp textured wall at 4 m (in focus) behind a strongly blurred sphere at 1 m.",
        "camera": cam, "lens": {"preset": "ideal", "blades": 6, "curvature": 0.3}, "background": [0, 0, 0],
        "materials": {"wall": {"color": {"checker": {"a": [0.85, 0.8, 0.7], "b": [0.15, 0.2, 0.3], "scale": 0.05}}},
                      "ball": {"color": {"gradient": {"a": [0.9, 0.3, 0.1], "b": [1.0, 0.9, 0.3],
                                                      "from": [0.0, -0.04, -1.0], "to": [0.0, 0.04, -1.0]}}}},
        "primitives": [
            {"type": "rectangle", "center": [0, 0, -4], "u": [3, 0, 0], "v": [0, 2, 0], "material": "wall"},
            {"type": "sphere", "center": [-0.03, 0.0, -1.0], "radius": 0.045, "material": "ball"},
            point_light(cam, 200, 30, 4.0, [60.0, 60.0, 50.0]),
        ]})


def scene4():
    cam = camera((240, 160), 85, 1.8, 1.5)
    lights = []
    for k, (x, y) in enumerate([(20, 20), (60, 40), (110, 25), (170, 35), (215, 20), (30, 135), (200, 130),
                                 (140, 140)]):
        lights.append(point_light(cam, x, y, 8.0, [[200, 150, 80], [80, 150, 220], [220, 220, 200]][k % 3]))
    save("04_sharp_fg_over_blurred_bg.json", {
        "comment": "A sharp card and sphere at 1.5 m (in focus) over a blurred checker wall with lights at 8 m.",
        "camera": cam, "preset": "ideal", "background": [0, 0, 0],
        "materials": {"wall": {"color": {"checker": {"a": [0.6, 0.55, 0.5], "b": [0.1, 0.12, 0.15], "scale": 0.25}}},
                      "card": {"color": {"image": {"file": "textures/poster.png"}}}},
        "primitives": [
            {"type": "rectangle", "center": [0, 0, -8.2], "u": [12, 0, 0], "v": [0, 8, 0], "material": "wall"},
            {"type": "rectangle", "center": [-0.03, 0.0, -1.5], "u": [0.12, 0, 0], "v": [0, 0.12, 0],
             "material": "card"},
            {"type": "sphere", "center": [0.1, -0.02, -1.5], "radius": 0.035,
             "material": {"color": [0.2, 0.7, 0.3]}},
        ] + lights})


def scene5():
    cam = camera((240, 160), 85, 1.4, 1.2)
    bars = []
    for k in range(-6, 7):
        bars.append({"type": "rectangle", "center": [k * 0.025, 0, -1.2], "u": [0.004, 0, 0], "v": [0, 0.5, 0],
                     "material": "bar"})
    bars.append({"type": "rectangle", "center": [0, 0.03, -1.2], "u": [0.4, 0, 0], "v": [0, 0.004, 0],
                 "material": "bar"})
    lights = []
    for k, (x, y) in enumerate([(40, 40), (95, 55), (150, 45), (205, 60), (60, 110), (120, 120), (185, 105)]):
        lights.append(point_light(cam, x, y, 6.0, [[250, 180, 90], [120, 180, 250], [250, 250, 230]][k % 3]))
    save("05_fence_lights.json", {
        "comment": "A fence of thin bars at 1.2 m (in focus) in front of lights at 6 m: the bars cut through "
                   "the blurred discs (partial occlusion).",
        "camera": cam, "preset": "ideal", "background": [0, 0, 0],
        "materials": {"bar": {"color": [0.35, 0.3, 0.25]}},
        "primitives": bars + lights})


def scene6():
    cam = camera((240, 160), 100, 1.8, 2.0)
    lights = []
    for j, y in enumerate([14, 47, 80, 113, 146]):
        for i, x in enumerate([14, 49, 84, 120, 156, 191, 226]):
            lights.append(point_light(cam, x, y, 12.0, [220.0, 200.0, 170.0]))
    save("06_cats_eye_corners.json", {
        "comment": "A grid of lights at 12 m, focus at 2 m, with a cat's eye lens (s = 1 - 0.55 q^2): discs "
                   "at the centre, ellipses with the short axis pointing at the centre in the corners.",
        "camera": cam, "lens": {"name": "cat's eye", "cats_eye": {"k": 0.55, "gamma": 2.0}},
        "background": [0, 0, 0], "primitives": lights})


def scene7():
    cam = camera((320, 240), 50, 1.4, 2.0, sensor=24.0)
    prims = [
        {"type": "plane", "point": [0, -0.35, 0], "normal": [0, 1, 0], "tangent": [1, 0, 0],
         "material": {"color": {"checker": {"a": [0.7, 0.68, 0.6], "b": [0.12, 0.1, 0.1], "scale": 0.15}}}},
        {"type": "rectangle", "center": [-0.25, 0.0, -2.0], "u": [0.3, 0, 0], "v": [0, 0.3, 0],
         "material": {"color": {"image": {"file": "textures/poster.png"}}}},
        {"type": "sphere", "center": [0.3, -0.2, -2.6], "radius": 0.15,
         "material": {"color": {"gradient": {"a": [0.1, 0.2, 0.6], "b": [0.5, 0.8, 1.0],
                                             "from": [0.3, -0.35, -2.6], "to": [0.3, -0.05, -2.6]}}}},
        {"type": "disc", "center": [0.12, 0.08, -0.8], "normal": [0, 0, 1], "radius": 0.03,
         "material": {"color": [0.9, 0.4, 0.2]}},
    ]
    for k in range(-3, 4):  # a near fence post row at 1.1 m, left half
        prims.append({"type": "rectangle", "center": [-0.2 + k * 0.035, -0.05, -1.1], "u": [0.006, 0, 0],
                      "v": [0, 0.6, 0], "material": {"color": [0.3, 0.25, 0.2]}})
    for k, (x, y, z) in enumerate([(40, 40, 9.0), (90, 30, 9.0), (150, 45, 14.0), (220, 35, 9.0), (280, 50, 14.0),
                                   (300, 20, 20.0), (250, 85, 20.0), (20, 90, 14.0)]):
        prims.append(point_light(cam, x, y, z, [[300, 200, 90], [100, 170, 300], [300, 280, 250]][k % 3]))
    save("07_composition.json", {
        "comment": "A mix: a checker floor, a textured card at the focus (2 m), a sphere behind it, a blurred "
                   "disc and fence posts in front, lights far behind; the vintage lens.",
        "camera": cam, "preset": "vintage", "background": [0.01, 0.012, 0.02], "primitives": prims})


if __name__ == "__main__":
    os.makedirs(os.path.join(HERE, "textures"), exist_ok=True)
    poster_texture(os.path.join(HERE, "textures", "poster.png"))
    for f in (scene1, scene2, scene3, scene4, scene5, scene6, scene7):
        f()
    print("wrote", HERE)
