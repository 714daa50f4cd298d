#!/usr/bin/env python3
"""Charts for `bokeh compare` (docs/compare.md): error against time, one point
per method, the Pareto front marked, one chart per scene and one overall; and
the stability sweep's error against level.

    /usr/bin/python3 plot_report.py OUT_DIR

Reads OUT_DIR/results.json, writes OUT_DIR/charts/*.png. `bokeh compare`
embeds this script, writes it into its output folder and runs it; it needs
matplotlib (Debian: python3-matplotlib) and nothing else.
"""
import json
import math
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = [("rmse_tm", "RMSE, tone-mapped (clip + sRGB)"), ("rmse_lin", "RMSE, linear HDR")]
COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def pareto(points):
    """Indices of the points no other point beats on both time and error (lower is better)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def chart(ax, pts, metric_label, colors):
    """pts: list of (name, time_ms, error). Points far above the rest (more than
    2x the median error) are drawn as arrows at the top edge with their value,
    so that they do not squash the others. The y axis spans the rest, not from 0."""
    if not pts:
        ax.text(0.5, 0.5, "no successful runs", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel("time per frame (ms, median wall clock)")
        ax.set_ylabel(metric_label)
        return
    xy = [(t, e) for _, t, e in pts]
    front = set(pareto(xy))
    errs = sorted(e for _, e in xy)
    med = errs[len(errs) // 2]
    inliers = [e for e in errs if e <= 2 * med] or errs
    lo, hi = min(inliers), max(inliers)
    pad = max(0.12 * (hi - lo), 0.03 * abs(hi), 1e-12)
    top, bottom = hi + pad, max(0.0, lo - pad)
    # labels: alternate above and below, in time order, so that neighbours do not collide
    order = sorted(range(len(pts)), key=lambda k: (pts[k][1], pts[k][2]))
    for rank, k in enumerate(order):
        name, t, e = pts[k]
        on = k in front
        if e > top:
            ax.annotate(f"{name}: {e:.3g} (above the chart)", xy=(t, top), xycoords="data", xytext=(8, -12),
                        textcoords="offset points", ha="left", fontsize=8, color=colors[name])
            ax.scatter([t], [top], marker="^", s=60, color=colors[name], clip_on=False, zorder=4,
                       edgecolors="black" if on else "none", label=name)
            continue
        ax.scatter([t], [e], s=70 if on else 40, color=colors[name], edgecolors="black" if on else "none",
                   linewidths=1.2, zorder=3, label=name)
        if on:
            dy = 6 if rank % 2 == 0 else -11
            ax.annotate(name, (t, e), textcoords="offset points", xytext=(5, dy), fontsize=8)
    fr = sorted(front, key=lambda k: xy[k][0])
    fx = [xy[k][0] for k in fr]
    fy = [min(xy[k][1], top) for k in fr]
    if len(fr) > 1:
        ax.step(fx, fy, where="post", color="black", lw=1, ls="--", zorder=2, label="Pareto front")
    else:
        ax.plot(fx, fy, ls="none", marker="o", mfc="none", mec="black", ms=12, label="Pareto front")
    times = [t for t, _ in xy]
    if min(times) > 0 and max(times) / min(times) > 4:
        ax.set_xscale("log")
    ax.set_ylim(bottom, top)
    ax.set_xlabel("time per frame (ms, median wall clock)")
    ax.set_ylabel(metric_label)
    ax.grid(True, alpha=0.3, which="both")


def method_colors(data):
    return {m["name"]: COLORS[i % len(COLORS)] for i, m in enumerate(data["methods"])}


def figure(title, rows_by_metric, colors, note, path):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), dpi=100)
    for ax, (metric, label) in zip(axes, PANELS):
        chart(ax, rows_by_metric[metric], label, colors)
    fig.suptitle(title, fontsize=11)
    # one legend for both panels, under them (every method, the front's marker)
    handles, labels = {}, []
    for ax in axes:
        for h, l in zip(*ax.get_legend_handles_labels()):
            if l not in handles:
                handles[l] = h
                labels.append(l)
    if labels:
        fig.legend([handles[l] for l in labels], labels, loc="lower center", ncol=min(8, len(labels)), fontsize=8,
                   frameon=False, bbox_to_anchor=(0.5, 0.055 if note else 0.0))
    if note:
        fig.text(0.01, 0.01, note, fontsize=8, color="#a00")
    fig.tight_layout(rect=(0, 0.12 if note else 0.08, 1, 0.95))
    fig.savefig(path)
    plt.close(fig)


def main():
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    with open(os.path.join(out, "results.json")) as f:
        data = json.load(f)
    charts = os.path.join(out, "charts")
    os.makedirs(charts, exist_ok=True)
    colors = method_colors(data)
    rows = data["rows"]
    main_rows = [r for r in rows if not r["axis"]]
    cases = [c for c in data["cases"] if not c["axis"] and c["run"]]

    # one chart per scene
    for c in cases:
        rs = [r for r in main_rows if r["case"] == c["id"]]
        ok = [r for r in rs if r["status"] == "ok" and r["time_ms"] is not None]
        bad = [f'{r["method"]} ({r["status"]})' for r in rs if r["status"] != "ok"]
        per = {m: [(r["method"], r["time_ms"], r[m]) for r in ok if r[m] is not None] for m, _ in PANELS}
        figure(f'{c["id"]}  ({c["width"]}x{c["height"]}, max sprite radius {c["max_coc_px"] or 0:.1f} px)', per,
               colors, ("not on the chart: " + ", ".join(bad)) if bad else "", os.path.join(charts, f'chart_{c["id"]}.png'))

    # overall: mean error over scenes, geometric mean time, for methods that succeeded everywhere
    if cases:
        per = {m: [] for m, _ in PANELS}
        left_out = []
        for m in data["methods"]:
            rs = [r for r in main_rows if r["method"] == m["name"]]
            if not rs or any(r["status"] != "ok" for r in rs):
                left_out.append(m["name"])
                continue
            t = math.exp(sum(math.log(max(r["time_ms"], 1e-3)) for r in rs) / len(rs))
            for metric, _ in PANELS:
                vals = [r[metric] for r in rs if r[metric] is not None]
                if vals:
                    per[metric].append((m["name"], t, sum(vals) / len(vals)))
        names = ", ".join(c["id"] for c in cases)
        figure(f"all scenes ({len(cases)}): mean error against geometric-mean time", per, colors,
               ("left out (not ok on every scene): " + ", ".join(left_out)) if left_out else "",
               os.path.join(charts, "chart_overall.png"))
        print("charts: overall over", names)

    # the stability sweep
    metric = data["settings"].get("sweep_metric", "rmse_tm")
    thr = data["settings"].get("fail_threshold")
    axis_label = {"coc": "largest sprite radius in the frame (px)", "edge": "depth-edge blur sigma (px)",
                  "noise": "relative depth noise sigma"}
    for axis in ("coc", "edge", "noise"):
        fails = [f for f in data.get("where_methods_fail", []) if f["axis"] == axis]
        if not fails:
            continue
        scenes = []
        for f in fails:
            if f["scene"] not in scenes:
                scenes.append(f["scene"])
        n = len(scenes)
        cols = min(n, 4)
        rows_n = (n + cols - 1) // cols
        fig, axes = plt.subplots(rows_n, cols, figsize=(3.6 * cols, 3.0 * rows_n), dpi=100, squeeze=False)
        for k, sc in enumerate(scenes):
            ax = axes[k // cols][k % cols]
            for f in [f for f in fails if f["scene"] == sc]:
                xs = list(range(len(f["levels"])))
                ys = [v if v is not None else float("nan") for v in f["values"]]
                if f["method"].startswith("("):
                    ax.plot(xs, ys, ls="--", color="grey", lw=1, label=f["method"])
                    continue
                col = colors.get(f["method"], "k")
                ax.plot(xs, ys, marker="o", ms=3, color=col, label=f["method"])
                nl = f.get("noise_limited") or []
                hx = [x for x, n in zip(xs, nl) if n]
                if hx:  # noise-limited levels: hollow, larger markers
                    ax.plot(hx, [ys[x] for x in hx], ls="none", marker="o", ms=7, mfc="white", mec=col, zorder=3)
                for x, st in zip(xs, f["status"]):
                    if st != "ok":
                        ax.plot([x], [thr or 0], marker="x", color=colors.get(f["method"], "k"), ms=8)
            lv = fails[0]["levels"]
            ax.set_xticks(range(len(lv)))
            ax.set_xticklabels([f"{v:g}" for v in lv], fontsize=8)
            if thr is not None:
                ax.axhline(thr, color="red", ls=":", lw=1)
            ax.set_yscale("log")
            ax.set_title(sc, fontsize=9)
            ax.set_xlabel(axis_label[axis], fontsize=8)
            ax.set_ylabel(metric, fontsize=8)
            ax.grid(True, alpha=0.3, which="both")
            if k == 0:
                ax.legend(fontsize=7)
        for k in range(n, rows_n * cols):
            axes[k // cols][k % cols].axis("off")
        fig.suptitle((f"stability sweep: {axis} (red dotted: fail threshold {thr:g}; hollow: noise-limited; "
                      "grey dashed: the reference's own noise)") if thr is not None else axis, fontsize=10)
        fig.tight_layout()
        fig.savefig(os.path.join(charts, f"sweep_{axis}.png"))
        plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
