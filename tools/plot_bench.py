#!/usr/bin/env python3
"""Chart bench_render CSVs: ms per frame against the largest blur radius, one
line per path and mode, the memory floor dashed, and the reference methods
that ../shared/docs/platform.md measured on this machine for a plain disc.

    tools/plot_bench.py OUT.png CONSTANT.csv RAMP.csv [MORE_RAMP.csv ...]

MORE_RAMP.csv: further runs of the ramp frame (another --detail or
--layer-plan), drawn thin on its panel for comparison, labelled from their
rows' detail and layer_plan columns (CSVs from before the layer_plan column:
a name holding "radiusplan" is labelled --layer-plan radius).
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

# platform.md, 1080p, plain disc, PoCL on this machine (ms at r = 16 and 64)
REFERENCE = {
    "disc gather": {16: 470, 64: 7400},
    "tile-binned sprites": {16: 390, 64: 5600},
    "row spreading (prototype)": {16: 170, 64: 600},
}


def load(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def plan_of(rows, path):
    p = [r.get("layer_plan") or "" for r in rows if r["path"] == path and r["mode"] == "fast"]
    return p[0] if p else ""


def detail_of(rows, path, mode):
    d = [r.get("detail", "") for r in rows if r["path"] == path and r["mode"] == mode]
    return f"{float(d[0]):g}" if d and d[0] != "" else "?"


def panel(ax, rows, title, reference, extra=()):
    styles = {("opencl", "fast"): ("C0", "-"), ("opencl", "bands"): ("C0", "--"), ("opencl", "span"): ("C0", ":"),
              ("cpu", "fast"): ("C1", "-"), ("cpu", "bands"): ("C1", "--"), ("cpu", "span"): ("C1", ":"),
              ("opencl", "exact"): ("C0", "-."), ("cpu", "exact"): ("C1", "-.")}
    for (path, mode), (col, ls) in styles.items():
        pts = sorted((float(r["r_max"]), float(r["median_ms"])) for r in rows
                     if r["path"] == path and r["mode"] == mode)
        if not pts:
            continue
        label = f"{path} {mode}" + (f" (--detail {detail_of(rows, path, mode)}, stamps, default)" if mode == "fast"
                                    else f" (--detail {detail_of(rows, path, mode)} --no-stamps)" if mode == "bands"
                                    else " (--detail 0 --no-stamps)" if mode == "span" else "")
        ax.plot([p[0] for p in pts], [p[1] for p in pts], ls, color=col, marker="o", label=label)
    for (tag, more), mk in zip(extra, ("x", "+", "1", "2")):
        for path, col in (("opencl", "C0"), ("cpu", "C1")):
            pts = sorted((float(r["r_max"]), float(r["median_ms"])) for r in more
                         if r["path"] == path and r["mode"] == "fast")
            if pts:
                plan = plan_of(more, path) or ("radius" if tag else "")
                setting = f"--layer-plan {plan}" if plan == "radius" else f"--detail {detail_of(more, path, 'fast')}"
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "-", lw=0.8, alpha=0.6, color=col, marker=mk,
                        label=f"{path} fast {setting}")
    for path, col in (("opencl", "C0"), ("cpu", "C1")):
        fl = [float(r["median_ms"]) for r in rows if r["path"] == path and r["mode"] == "floor"]
        if fl:
            ax.axhline(fl[0], color=col, ls="--", lw=0.8, label=f"{path} memory floor ({fl[0]:.1f} ms)")
    if reference:
        for (name, pts), mk in zip(REFERENCE.items(), ("s", "^", "v")):
            ax.plot(list(pts.keys()), list(pts.values()), mk, color="gray", ls="none", label=f"{name} (platform.md, a quieter machine)")
    ax.axhline(150, color="red", lw=0.8, ls="-.", label="speed target 150 ms")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks([8, 16, 32, 64])
    ax.set_xticklabels(["8", "16", "32", "64"])
    ax.set_xlabel("largest blur radius R (px)")
    ax.set_ylabel("ms per 1920 x 1080 frame")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    # beside the panel: inside, it hid curves whenever the times moved
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def main():
    out, const_csv, ramp_csv = sys.argv[1:4]
    c, r = load(const_csv), load(ramp_csv)
    # an extra run's setting: from its rows (older CSVs: the layer plan from the name)
    extra = [("radiusplan" in p, load(p)) for p in sys.argv[4:]]
    cpu = c[0]["cpu"] if c else ""
    fig, axes = plt.subplots(1, 2, figsize=(18, 5))
    panel(axes[0], c, "every pixel blurred by R, round aperture, flat profile", True)
    panel(axes[1], r, "receding textured ground (radii -R/2 .. R), full lens model:\n"
                      "tabulated profile, 7 curved blades, cat's eye 0.35", False, extra)
    fig.suptitle(f"bench_render, {cpu}, 2 cores, PoCL 3.1 on the CPU", fontsize=11)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if __name__ == "__main__":
    main()
