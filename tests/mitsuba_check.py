#!/usr/bin/env python3
"""Independent cross-check of `bokeh trace` against Mitsuba 3's thinlens camera.

    .venv/bin/python tests/mitsuba_check.py --bokeh build/bokeh [--keep DIR]

Builds a scene of emitters in front of, at and behind the focus plane (with a
card partly occluding a far light, and a tilted panel straddling focus),
renders it with `bokeh trace` (flat profile, round aperture, no cat's eye:
the lens Mitsuba's thinlens camera models) and with Mitsuba (scalar_rgb), and
compares the two within their measured Monte Carlo noise.

Exit status: 0 agree, 1 disagree (or mitsuba missing while CI=true), 77
skipped (mitsuba missing outside CI; CTest's SKIP_RETURN_CODE).

The exporter, to_mitsuba(), maps our scene JSON (docs/scene-format.md) to a
Mitsuba scene dictionary:
  - camera: thinlens with aperture_radius = A / 2 = f / (2 N) in scene units,
    focus_distance = S, and fov_axis "x" with fov = 2 atan(W / (2 v)), where
    v = f S / (S - f) is the image distance: our pinhole projection has a
    focal length of v (not f) in pixels * W / w, exactly like Mitsuba's
    thinlens, whose film maps onto the focus plane through `fov`.  Both put
    image row 0 at the top and +x (camera right) on the right.
  - hdrfilm with a box reconstruction filter: a pixel is the mean over its
    area, as in our reference.
  - emissive and constant unlit ("color") materials become area emitters
    with that radiance (an unlit surface under unit light *is* a
    view-independent emitter).  Mitsuba's area lights emit from the front face
    only; ours from both, so discs and rectangles are oriented to face the
    camera.  Textures are not exported (Mitsuba's UV maps differ).
  - spheres -> sphere, discs -> disk, rectangles -> rectangle (to_world maps
    [-1, 1]^2 onto centre +- u/2 +- v/2), infinite planes -> a rectangle 1e4
    scene units on a side.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time


def skip_or_fail(msg):
    if os.environ.get("CI", "").lower() == "true":
        print("mitsuba_check: FAIL: " + msg + " (CI=true: the cross-check must run)")
        sys.exit(1)
    print("mitsuba_check: SKIP: " + msg)
    sys.exit(77)


try:
    import numpy as np
    import mitsuba as mi
except ImportError as e:  # pragma: no cover
    skip_or_fail("cannot import mitsuba or numpy (%s); run scripts/deps.sh, then use .venv/bin/python" % e)


# ---------------------------------------------------------------- geometry

def sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def norm(a):
    n = math.sqrt(dot(a, a))
    return [a[0] / n, a[1] / n, a[2] / n]


class Cam:
    """Our thin-lens camera (src/trace/tracer.h, TraceCamera)."""

    def __init__(self, c):
        units = {"m": 1000.0, "cm": 10.0, "mm": 1.0}[c.get("units", "m")]
        self.w, self.h = c["resolution"]
        self.f = c["focal_length_mm"]
        self.N = c["f_stop"]
        self.S = c["focus_distance"]
        Smm = self.S * units
        self.v = self.f * Smm / (Smm - self.f)
        self.W = c.get("sensor_width_mm", 36.0)
        if "fov_deg" in c:
            self.W = 2 * self.v * math.tan(0.5 * math.radians(c["fov_deg"]))
        self.fx = self.v * self.w / self.W
        self.lens_radius = 0.5 * self.f / self.N / units
        self.o = c.get("position", [0, 0, 0])
        self.fwd = norm(sub(c["look_at"], self.o))
        self.right = norm(cross(self.fwd, c.get("up", [0, 1, 0])))
        self.up = cross(self.right, self.fwd)
        self.units = units

    def project(self, p):
        q = sub(p, self.o)
        z = dot(q, self.fwd)
        return 0.5 * self.w + self.fx * dot(q, self.right) / z, 0.5 * self.h - self.fx * dot(q, self.up) / z, z

    def radius_px(self, z):
        """Signed sprite radius, model.md section 1."""
        A, f, S, zz = self.f / self.N, self.f, self.S * self.units, z * self.units
        return 0.5 * A * f * (zz - S) / (zz * (S - f)) * self.w / self.W


# ---------------------------------------------------------------- exporter

def _radiance(mat, where):
    for key in ("emission", "color"):
        if key in mat:
            v = mat[key]
            if not (isinstance(v, list) and len(v) == 3):
                raise ValueError(where + "." + key + ": only constant [r, g, b] radiance can be exported to Mitsuba")
            s = mat.get("strength", 1.0)
            return [float(x) * s for x in v]
    raise ValueError(where + ": material has neither emission nor color")


def _frame(n, t=None):
    """Orthonormal (t1, t2, n) for a unit normal n."""
    if t is None:
        h = [0, 1, 0] if abs(n[1]) < 0.9 else [1, 0, 0]
        t1 = norm(cross(h, n))
    else:
        t1 = norm(sub(t, [n[0] * dot(t, n), n[1] * dot(t, n), n[2] * dot(t, n)]))
    return t1, cross(n, t1)


def _matrix(c1, c2, c3, t):
    """4x4 with columns c1, c2, c3 and translation t."""
    return mi.ScalarTransform4f([[c1[0], c2[0], c3[0], t[0]], [c1[1], c2[1], c3[1], t[1]],
                                 [c1[2], c2[2], c3[2], t[2]], [0, 0, 0, 1]])


def to_mitsuba(scene, spp=64):
    cam = Cam(scene["camera"])
    # Mitsuba's thinlens is a uniform disc: only the ideal lens can be compared
    lens = scene.get("lens", {})
    flat = lambda p: p in ("flat", {"profile": "flat"})
    if scene.get("preset", "ideal") != "ideal" or "lens_file" in scene or lens.get("preset", "ideal") != "ideal" \
            or lens.get("blades", 0) != 0 or lens.get("cats_eye", {}).get("k", 0) != 0 \
            or not all(flat(lens.get(k, "flat")) for k in ("profile", "far", "near")):
        raise ValueError("the Mitsuba export needs the ideal lens (flat profile, round, no cat's eye)")
    fov = 2 * math.degrees(math.atan(0.5 * cam.W / cam.v))
    target = [cam.o[i] + cam.fwd[i] for i in range(3)]
    d = {
        "type": "scene",
        # only directly visible emission: our surfaces do not scatter
        "integrator": {"type": "path", "max_depth": 1},
        "sensor": {
            "type": "thinlens",
            "aperture_radius": cam.lens_radius,
            "focus_distance": cam.S,
            "fov": fov,
            "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=cam.o, target=target, up=cam.up),
            "film": {"type": "hdrfilm", "width": cam.w, "height": cam.h, "rfilter": {"type": "box"},
                     "pixel_format": "rgb", "component_format": "float32"},
            "sampler": {"type": "independent", "sample_count": spp},
        },
    }
    bg = scene.get("background", [0, 0, 0])
    if any(x > 0 for x in bg):
        d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": bg}}
    mats = scene.get("materials", {})
    for i, p in enumerate(scene["primitives"]):
        where = "primitives[%d]" % i
        m = p["material"]
        m = mats[m] if isinstance(m, str) else m
        L = _radiance(m, where + ".material")
        emitter = {"type": "area", "radiance": {"type": "rgb", "value": L}}
        black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}}
        t = p["type"]
        if t == "sphere":
            shape = {"type": "sphere", "center": p["center"], "radius": p["radius"]}
        else:
            if t == "rectangle":
                c = p["center"]
                u = [0.5 * x for x in p["u"]]
                v = [0.5 * x for x in p["v"]]
                n = norm(cross(p["u"], p["v"]))
            else:
                c = p["center"] if t == "disc" else p["point"]
                n = norm(p["normal"])
                t1, t2 = _frame(n, p.get("tangent"))
                r = p["radius"] if t == "disc" else 5e3
                u = [r * x for x in t1]
                v = [r * x for x in t2]
            # face the camera: Mitsuba's area emitters are one-sided (+z local)
            if dot(n, sub(cam.o, c)) < 0:
                v = [-x for x in v]
                n = [-x for x in n]
            shape = {"type": "disk" if t == "disc" else "rectangle", "to_world": _matrix(u, v, n, c)}
        shape["emitter"] = emitter
        shape["bsdf"] = black
        d["p%03d" % i] = shape
    return d, cam


# ---------------------------------------------------------------- the test scene

def check_scene():
    """Emitters straddling the focus plane; an occluding card; a tilted panel."""
    camera = {"resolution": [160, 120], "focal_length_mm": 85, "sensor_width_mm": 24, "f_stop": 1.4,
              "focus_distance": 2.0, "position": [0.1, 0.05, 0.4], "look_at": [0.1, 0.03, -1.6],
              "up": [0, 1, 0], "units": "m"}
    cam = Cam(camera)

    def at(px, py, z):
        """World point at planar depth z on the pinhole ray through image position (px, py)."""
        X = (px - 0.5 * cam.w) / cam.fx * z
        Y = -(py - 0.5 * cam.h) / cam.fx * z
        return [cam.o[i] + cam.right[i] * X + cam.up[i] * Y + cam.fwd[i] * z for i in range(3)]

    def light(px, py, z, r_img, rgb):
        return {"type": "sphere", "center": at(px, py, z), "radius": r_img * z / cam.fx,
                "material": {"emission": rgb}}

    prims = [
        light(22, 22, 1.0, 3.0, [40, 30, 20]),     # R = -9 px, in front
        light(70, 25, 1.4, 2.5, [20, 40, 20]),     # R = -3.9 px
        light(125, 28, 3.0, 3.0, [20, 25, 45]),    # R = +3 px, behind
        light(30, 90, 20.0, 3.0, [60, 60, 60]),    # R = +8.1 px
        light(136, 92, 6.0, 3.0, [50, 30, 30]),    # R = +6 px, partly hidden by the card below
        {"type": "disc", "center": at(80, 62, 2.0), "normal": [0, 0, 1], "radius": 5 * 2.0 / cam.fx,
         "material": {"emission": [8, 8, 4]}},   # in focus
        {"type": "rectangle", "center": at(146, 92, 1.2), "u": [0.012, 0, 0], "v": [0, 0.03, 0],
         "material": {"color": [0.4, 0.4, 0.45]}},  # the card, R = -6 px
        {"type": "rectangle", "center": at(85, 100, 2.0), "u": [0.05, 0, 0.6], "v": [0, 0.012, 0],
         "material": {"emission": [1.5, 3.0, 1.0]}},  # tilted, from 1.7 to 2.3 m
    ]
    return {"camera": camera, "lens": {"name": "thin lens", "blades": 0, "profile": "flat"},
            "background": [0, 0, 0], "primitives": prims}, cam


# ---------------------------------------------------------------- comparison

def read_exr(path):
    b = mi.Bitmap(path)
    s = b.struct_()
    names = [s[i].name for i in range(len(s))]
    a = np.array(b, dtype=np.float64)
    return {n: a[:, :, i] for i, n in enumerate(names)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bokeh", required=True, help="the bokeh executable")
    ap.add_argument("--spp", type=int, default=512)
    ap.add_argument("--keep", help="keep the scene, the renders and previews in this directory")
    args = ap.parse_args()
    mi.set_variant("scalar_rgb")
    t0 = time.time()
    tmp = args.keep or tempfile.mkdtemp(prefix="bokeh_mitsuba_")
    os.makedirs(tmp, exist_ok=True)
    scene, cam = check_scene()
    scene_path = os.path.join(tmp, "crosscheck.json")
    with open(scene_path, "w") as f:
        json.dump(scene, f, indent=2)

    # ours: independent samples, so the per-pixel sample variance is the estimator's
    ref = os.path.join(tmp, "bokeh_ref.exr")
    r = subprocess.run([args.bokeh, "trace", scene_path, "--reference", ref, "--spp", str(args.spp), "--variance",
                        "--seed", "1"], capture_output=True, text=True)
    if r.returncode != 0:
        print("mitsuba_check: FAIL: bokeh trace: " + r.stdout + r.stderr)
        return 1
    print(r.stdout.strip() or r.stderr.strip())
    ch = read_exr(ref)
    ours = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
    var_o = np.stack([ch["var.R"], ch["var.G"], ch["var.B"]], axis=-1)

    # Mitsuba: two independent renders; their difference estimates its noise
    d, _ = to_mitsuba(scene, args.spp)
    ms = mi.load_dict(d)
    m1 = np.array(mi.render(ms, spp=args.spp, seed=1), dtype=np.float64)
    m2 = np.array(mi.render(ms, spp=args.spp, seed=2), dtype=np.float64)
    mit = 0.5 * (m1 + m2)
    var_m = 0.25 * (m1 - m2) ** 2  # unbiased per pixel for the variance of the mean of two
    if args.keep:
        mi.Bitmap(mit.astype(np.float32)).write(os.path.join(tmp, "mitsuba.exr"))

    ok = True
    # 1. the whole image: the squared difference must be what the two noises predict
    diff = ours - mit
    excess = diff ** 2 - var_o - var_m  # zero mean if the two estimate the same image
    n = excess.size
    z_mse = excess.sum() / math.sqrt((excess ** 2).sum())
    ratio = (diff ** 2).mean() / (var_o + var_m).mean()
    mad = np.abs(diff).mean() / mit.mean()
    mad_noise = (math.sqrt(2 / math.pi) * np.sqrt(var_o + var_m)).mean() / mit.mean()
    z_mean = diff.sum() / math.sqrt((var_o + var_m).sum())
    print("image: mean |bokeh - mitsuba| / mean = %.4f (noise alone: %.4f); MSE / noise MSE = %.3f (z %.2f); "
          "bias z = %.2f over %d values" % (mad, mad_noise, ratio, z_mse, z_mean, n))
    # Tolerances: z-scores within 5 (the noise estimates are unbiased, and a
    # sum over 57600 values is close to normal), and the mean abs difference
    # within 15% of what the noise alone gives (E|N(0, s)| = s sqrt(2/pi)).
    if abs(z_mse) > 5 or abs(z_mean) > 5 or mad > 1.15 * mad_noise:
        print("mitsuba_check: FAIL: the images differ by more than their noise")
        ok = False

    # 2. each object's energy, summed over a window around its image
    for i, p in enumerate(scene["primitives"]):
        c = p["center"]
        px, py, z = cam.project(c)
        half = int(math.ceil(abs(cam.radius_px(z)) + 6 + (12 if p["type"] == "rectangle" else 0)))
        y0, y1 = max(0, int(py) - half), min(cam.h, int(py) + half + 1)
        x0, x1 = max(0, int(px) - half), min(cam.w, int(px) + half + 1)
        eo = ours[y0:y1, x0:x1].sum()
        em = mit[y0:y1, x0:x1].sum()
        sd = math.sqrt(var_o[y0:y1, x0:x1].sum() + var_m[y0:y1, x0:x1].sum())
        z_e = (eo - em) / sd
        print("  %-9s z %5.2f m, R %+5.1f px: energy bokeh %9.2f mitsuba %9.2f (%+.2f%%, noise %.2f%%, z %+.2f)"
              % (p["type"], z, cam.radius_px(z), eo, em, 100 * (eo / em - 1), 100 * sd / em, z_e))
        # within 5 sigma of the combined noise and within 3%: the noise is ~0.5-1%
        if abs(z_e) > 5 or abs(eo / em - 1) > 0.03:
            print("mitsuba_check: FAIL: energy of primitives[%d] differs" % i)
            ok = False
    print("mitsuba_check: %s in %.1f s" % ("PASS" if ok else "FAIL", time.time() - t0))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
