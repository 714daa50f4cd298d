#!/usr/bin/env python3
"""Measures what --stratified buys on the sample scenes (docs/tracer.md).

    .venv/bin/python samples/scenes/measure_stratification.py --bokeh build/bokeh [--scenes 01 05] [--gt-spp 4096]

For each scene: a ground truth at --gt-spp stratified samples, then renders at
16, 64 and 256 spp, independent and stratified, three seeds each; prints the
RMSE over RGB against the ground truth (the ground truth's own error, about
the stratified RMSE at 256 spp times (256 / gt_spp)^0.7, is a few percent of
the smallest RMSE at 4096) and the rays/s that `bokeh trace` reported.
Reads EXRs through Mitsuba's Bitmap (the .venv of scripts/deps.sh).
"""
import argparse
import os
import re
import subprocess
import tempfile

import mitsuba as mi
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def trace(bokeh, scene, out, spp, strat, seed):
    cmd = [bokeh, "trace", scene, "--reference", out, "--spp", str(spp), "--seed", str(seed)]
    if strat:
        cmd.append("--stratified")
    r = subprocess.run(cmd, capture_output=True, text=True, check=True)
    m = re.search(r"([0-9.]+) M rays/s", r.stdout + r.stderr)
    return float(m.group(1)) if m else float("nan")


def rgb(path):
    return np.array(mi.Bitmap(path), dtype=np.float64)[:, :, :3]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bokeh", required=True)
    ap.add_argument("--scenes", nargs="*", default=["01", "02", "05", "07"])
    ap.add_argument("--gt-spp", type=int, default=4096)
    ap.add_argument("--spp", type=int, nargs="*", default=[16, 64, 256])
    ap.add_argument("--seeds", type=int, default=3)
    a = ap.parse_args()
    mi.set_variant("scalar_rgb")
    tmp = tempfile.mkdtemp(prefix="bokeh_strat_")
    files = sorted(f for f in os.listdir(HERE) if f.endswith(".json"))
    print("| scene | spp | RMSE independent | RMSE stratified | ratio | M rays/s (ind / strat) |")
    print("|---|---|---|---|---|---|")
    for key in a.scenes:
        scene = os.path.join(HERE, next(f for f in files if f.startswith(key)))
        gt = os.path.join(tmp, key + "_gt.exr")
        trace(a.bokeh, scene, gt, a.gt_spp, True, 1000)
        g = rgb(gt)
        for spp in a.spp:
            e = {False: 0.0, True: 0.0}
            speed = {False: [], True: []}
            for strat in (False, True):
                for seed in range(1, a.seeds + 1):
                    out = os.path.join(tmp, "%s_%d_%d_%d.exr" % (key, spp, strat, seed))
                    speed[strat].append(trace(a.bokeh, scene, out, spp, strat, seed))
                    e[strat] += ((rgb(out) - g) ** 2).mean() / a.seeds
            ri, rs = np.sqrt(e[False]), np.sqrt(e[True])
            print("| %s | %d | %.4g | %.4g | %.2f | %.1f / %.1f |" % (
                os.path.basename(scene), spp, ri, rs, rs / ri, np.median(speed[False]), np.median(speed[True])))


if __name__ == "__main__":
    main()
