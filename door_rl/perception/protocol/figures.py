"""The protocol's figures: the Figure 15 analogue (`write_figure`) and the box-size method against
the depth method (`write_depth_figure`).

Layer: perception (may import door_rl.io, door_rl.robot, door_rl.validation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from door_rl.perception.protocol.config import DEPTH_POSITION_TARGET_MM, DISTANCE_TARGET_MM, POSITION_TARGET_MM
from door_rl.perception.protocol.depth import HONEST_SETS


def write_figure(result: dict, path, title: str = "") -> Path:
    """The Figure 15 analogue from one box source's result (`analyse`): K against D to the handle's
    front with the fit and the pinhole line; K against D to the door face with its fit and the
    paper's curve; the other sets' distance and 3-D errors against D."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    raw = result["raw"]
    D, K = np.asarray(raw["fit_set"]["distance_cm"]), np.asarray(raw["fit_set"]["K"])
    levels = np.unique(D)
    means = np.array([K[D == d].mean() for d in levels])
    standoff = result["fit_door_face"]["standoff_cm"]
    grid = np.linspace(levels.min(), levels.max(), 200)
    fig = Figure(figsize=(15, 4.2))
    FigureCanvasAgg(fig)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for ax, shift, fit_key, label in ((ax1, 0.0, "fit", "D to the handle's front [cm]"),
                                      (ax2, standoff, "fit_door_face", "D to the door face [cm]")):
        f = result[fit_key]
        ax.scatter(D + shift, K, s=8, alpha=0.35, color="tab:blue", label="measurements")
        ax.plot(levels + shift, means, "o-", color="tab:blue", ms=3, lw=1, label="mean per distance")
        ax.plot(grid + shift, f["a"] * (grid + shift) ** f["b"], color="tab:red", lw=1.5,
                label=f"fit K = {f['a']:.3f}·D^{f['b']:.3f}")
        ax.set_xlabel(label)
        ax.set_ylabel("K = L / x")
        ax.grid(alpha=0.3)
    p = result["pinhole"]
    ax1.plot(grid, p["a"] * grid ** -1.0, "--", color="gray", lw=1, label=f"flat handle, pinhole K = {p['a']:.3f}/D")
    g = result["geometry"]
    ax1.plot(grid, g["a"] * grid ** g["b"], ":", color="black", lw=1.2,
             label=f"3-D silhouette, no pixels: {g['a']:.3f}·D^{g['b']:.3f}")
    pa, pb = result["paper"]["a"], result["paper"]["b"]
    ax2.plot(grid + standoff, pa * (grid + standoff) ** pb, "--", color="black", lw=1,
             label=f"paper K = {pa:.3f}·D^{pb:.3f}")
    for ax in (ax1, ax2):
        ax.legend(fontsize=8)
    floor_mm = 0.1  # errors below are drawn at the floor of the log axis
    for name, colours in (("check_set", ("tab:blue", "tab:orange")), ("between_set", ("tab:green", "tab:red"))):
        if name not in raw:
            continue
        chk = raw[name]
        Dc = np.asarray(chk["distance_cm"])
        ax3.scatter(Dc, np.maximum(chk["distance_error_mm"], floor_mm), s=8, alpha=0.5, color=colours[0],
                    label=f"distance error ({name.replace('_', ' ')})")
        ax3.scatter(Dc + 0.8, np.maximum(chk["position_error_mm"], floor_mm), s=8, alpha=0.5, marker="x",
                    color=colours[1], label=f"3-D error ({name.replace('_', ' ')})")
    ax3.axhline(DISTANCE_TARGET_MM, color="black", lw=1, ls="--", label="4 mm")
    ax3.axhline(POSITION_TARGET_MM, color="black", lw=1, ls=":", label="1 cm")
    ax3.set_xlabel("D to the handle's front [cm]")
    ax3.set_ylabel("error [mm]")
    ax3.set_yscale("log")
    ax3.set_ylim(bottom=0.8 * floor_mm)
    ax3.grid(alpha=0.3)
    ax3.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def write_depth_figure(summary: dict, path, title: str = "") -> Path:
    """The distance error and the 3-D error against D, box-size method against depth method, for
    every box source of a run (`run_protocol`'s summary), over the honest sets: each measurement
    and each distance's median."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    floor_mm = 0.01  # errors below are drawn at the floor of the log axis
    # Line style last: the depth method's two box sources often give the same points (dashed over solid).
    styles = {("exact_boxes", "box size"): ("tab:blue", "o", "-"), ("detector", "box size"): ("tab:orange", "o", "-"),
              ("exact_boxes", "depth"): ("tab:green", "x", "-"), ("detector", "depth"): ("tab:red", "x", "--")}
    for source in ("exact_boxes", "detector"):
        if source not in summary or source not in summary.get("depth_method", {}):
            continue
        box_raw, depth_raw = summary[source]["raw"], summary["depth_method"][source]["raw"]
        for method, raw, keys in (("box size", box_raw, ("distance_error_mm", "position_error_mm")),
                                  ("depth", depth_raw, ("distance_error_signed_mm", "position_error_mm"))):
            parts = [raw[name] for name in HONEST_SETS if "position_error_mm" in raw.get(name, {})]
            if not parts:
                continue
            d = np.concatenate([p["distance_cm"] for p in parts])
            colour, marker, line = styles[(source, method)]
            label = f"{method}, {source.replace('_', ' ')}"
            for ax, key in zip(axes, keys):
                e = np.abs(np.concatenate([p[key] for p in parts]))
                levels = np.unique(d)
                ax.scatter(d, np.maximum(e, floor_mm), s=6, alpha=0.25, color=colour, marker=marker)
                ax.plot(levels, [max(np.median(e[d == v]), floor_mm) for v in levels], line, color=colour, lw=1.2,
                        label=label)
    axes[0].axhline(DISTANCE_TARGET_MM, color="black", lw=1, ls="--", label="4 mm")
    axes[1].axhline(DEPTH_POSITION_TARGET_MM, color="black", lw=1, ls="--", label="5 mm")
    for ax, what in zip(axes, ("distance error [mm]", "3-D error of the grip centre [mm]")):
        ax.set_xlabel("D to the handle's front [cm]")
        ax.set_ylabel(what)
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.8 * floor_mm)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle((title + ": " if title else "") + "check and midway sets, lines: median per distance", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
