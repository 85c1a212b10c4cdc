"""Shared plotting for the experiments: stick figures, convergence curves, spine angle plots.

matplotlib (Agg backend, no display) is needed here only; the solver never imports it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from experiments.metrics import bone_regions, spine_bones
from solver.body.hanim import SPINE_REGIONS
from solver.body.models import Model

REGION_COLOURS = {
    "lumbar": "tab:orange",
    "thoracic": "tab:green",
    "cervical": "tab:purple",
    "head": "tab:red",
}
MODEL_COLOURS = {"coupled": "tab:blue", "uncoupled": "tab:red"}
#: World axes drawn by each view: (horizontal, vertical), and the axis labels.
VIEWS = {
    "front": ((0, 2), "x (m, character's left)", "z (m)"),
    "side": ((1, 2), "y (m, character faces -y)", "z (m)"),
}


def model_colour(name: str) -> str:
    return MODEL_COLOURS["uncoupled" if name.startswith("uncoupled") else "coupled"]


def _bones(model: Model, q: np.ndarray):
    """Per bone: region colour key, head and tail positions (world), and the link from its
    parent bone's joint to its head."""
    sk = model.skeleton
    kin = sk.forward(q)
    last: dict[str, int] = {}
    for j, joint in enumerate(sk.joints):
        last[joint.bone_name] = j
    region_of = {b: r for r, bones in model.regions.items() for b in bones}
    out = []
    for bone, j in last.items():
        head = kin.positions[j]
        tail = head + kin.rotations[j][:, 1] * model.bone_lengths.get(bone, 0.0)
        first = next(i for i, jt in enumerate(sk.joints) if jt.bone_name == bone)
        parent = sk.parents[first]
        link = kin.positions[parent] if parent >= 0 else None
        out.append((region_of.get(bone, ""), head, tail, link))
    return out


def draw_posture(
    ax,
    model: Model,
    q: np.ndarray,
    view: str = "front",
    *,
    colour: str | None = None,
    alpha: float = 1.0,
    goals: Sequence[np.ndarray] = (),
) -> None:
    """The joint chain as lines and points in a front or side view; vertebrae coloured by
    region unless ``colour`` is given; ``goals`` as stars."""
    (h, v), xlabel, ylabel = VIEWS[view]
    for region, head, tail, link in _bones(model, q):
        c = colour or REGION_COLOURS.get(region, "0.3")
        spine = region in REGION_COLOURS
        if link is not None and np.linalg.norm(link - head) > 1e-9:
            ax.plot([link[h], head[h]], [link[v], head[v]], color="0.6", lw=0.8, alpha=alpha)
        ax.plot(
            [head[h], tail[h]],
            [head[v], tail[v]],
            color=c,
            lw=2.0 if spine else 1.2,
            alpha=alpha,
            solid_capstyle="round",
        )
        ax.plot(head[h], head[v], "o", color=c, ms=2.5 if spine else 1.5, alpha=alpha)
    for g in goals:
        g = np.asarray(g, dtype=float)
        if g.shape == (2, 3):  # an orientation goal: (origin, direction), drawn as an arrow
            o, d = g
            ax.annotate(
                "",
                (o[h] + d[h], o[v] + d[v]),
                (o[h], o[v]),
                arrowprops={"arrowstyle": "->", "color": "tab:blue", "lw": 1.5},
            )
        else:
            ax.plot(g[h], g[v], "*", color="tab:blue", ms=9, mec="k", mew=0.5)
    ax.set_xlabel(xlabel, fontsize=7)
    ax.set_ylabel(ylabel, fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)


def postures(
    path: Path,
    columns: Sequence[tuple[str, Model, np.ndarray, Sequence[np.ndarray]]],
    title: str,
) -> None:
    """A grid: one column per ``(label, model, q, goals)``, front view above, side below."""
    grid = [
        [(f"{label}\n{view} view", model, q, goals, view) for label, model, q, goals in columns]
        for view in ("front", "side")
    ]
    posture_grid(path, grid, title)


def posture_grid(
    path: Path,
    grid: Sequence[Sequence[tuple[str, Model, np.ndarray, Sequence[np.ndarray], str]]],
    title: str,
) -> None:
    """Rows of ``(label, model, q, goals, view)`` panels, at one scale per row."""
    rows, cols = len(grid), max(len(r) for r in grid)
    fig, axes = plt.subplots(rows, cols, figsize=(2.7 * cols, 3.3 * rows), squeeze=False)
    for r, row in enumerate(grid):
        for c, (label, model, q, goals, view) in enumerate(row):
            draw_posture(axes[r, c], model, q, view, goals=goals)
            axes[r, c].set_title(label, fontsize=8)
        for c in range(len(row), cols):
            axes[r, c].set_visible(False)
    _shared_limits(axes)
    handles = [plt.Line2D([], [], color=c, lw=2, label=r) for r, c in REGION_COLOURS.items()]
    handles.append(plt.Line2D([], [], ls="", marker="*", color="tab:blue", label="goal"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    _save(fig, path)


def _shared_limits(axes) -> None:
    """One square window per row, framing every panel's data, so the postures compare at
    one scale."""
    for row in axes:
        row = [ax for ax in row if ax.get_visible()]
        for ax in row:
            ax.relim()
            ax.autoscale_view()
        xs = [ax.get_xlim() for ax in row]
        ys = [ax.get_ylim() for ax in row]
        x0, x1 = min(x[0] for x in xs), max(x[1] for x in xs)
        y0, y1 = min(y[0] for y in ys), max(y[1] for y in ys)
        half = 0.55 * max(x1 - x0, y1 - y0)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        for ax in row:
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
            ax.set_aspect("equal", adjustable="box")


def convergence(path: Path, histories: Mapping[str, Mapping], title: str) -> None:
    """Error per priority level, ||dq|| and time per iteration, one curve per model.

    ``histories[model]`` holds ``errors`` (level name -> list), ``step_norm`` and ``seconds``.
    """
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 3.8))
    styles = ["-", "--", ":", "-."]
    for name, hist in histories.items():
        c = model_colour(name)
        for k, (level, values) in enumerate(hist["errors"].items()):
            axes[0].semilogy(
                np.maximum(values, 1e-12), styles[k % 4], color=c, label=f"{name}: {level} priority"
            )
        axes[1].semilogy(np.maximum(hist["step_norm"], 1e-16), color=c, label=name)
        axes[2].plot(1e3 * np.asarray(hist["seconds"]), ".", ms=3, color=c, label=name)
    axes[0].set_title("task error per priority level", fontsize=9)
    axes[0].set_ylabel("error norm (rad or m)")
    axes[1].set_title("||dq|| per iteration", fontsize=9)
    axes[1].set_ylabel("step norm")
    axes[2].set_title("time per iteration", fontsize=9)
    axes[2].set_ylabel("ms")
    axes[2].set_ylim(bottom=0)
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def swing_components(path: Path, data: Mapping[str, tuple[Model, np.ndarray]], title: str):
    """Per model, the swing (s_x, s_z) of every vertebra in the s_x - s_z plane (left) and
    along the chain (right), coloured by region."""
    fig, axes = plt.subplots(len(data), 2, figsize=(11.0, 3.6 * len(data)), squeeze=False)
    for row, (name, (model, angles)) in zip(axes, data.items(), strict=True):
        regions = bone_regions(model)
        deg = np.degrees(angles)
        for region in SPINE_REGIONS:
            idx = [i for i, r in enumerate(regions) if r == region]
            row[0].plot(
                deg[idx, 0],
                deg[idx, 1],
                "o-",
                color=REGION_COLOURS[region],
                ms=4,
                lw=0.6,
                label=region,
            )
        row[0].axhline(0, color="k", lw=0.5)
        row[0].axvline(0, color="k", lw=0.5)
        row[0].set_xlabel("s_x: flexion (+) / extension (-), deg")
        row[0].set_ylabel("s_z: lateral bending, deg")
        row[0].set_title(f"{name}: swing of each vertebra", fontsize=9)
        x = np.arange(len(regions))
        row[1].plot(x, deg[:, 0], "o-", label="s_x flexion", color="tab:blue", ms=3)
        row[1].plot(x, deg[:, 1], "s-", label="s_z lateral", color="tab:brown", ms=3)
        _region_spans(row[1], regions)
        row[1].set_xticks(x, spine_bones(model), rotation=90, fontsize=6)
        row[1].set_ylabel("deg")
        row[1].set_title(f"{name}: along the spine (bottom to top)", fontsize=9)
        for ax in row:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def _region_spans(ax, regions: Sequence[str]) -> None:
    ax.axhline(0, color="k", lw=0.5)
    start = 0
    for i in range(1, len(regions) + 1):
        if i == len(regions) or regions[i] != regions[start]:
            ax.axvspan(start - 0.5, i - 0.5, color=REGION_COLOURS[regions[start]], alpha=0.08)
            start = i


def torsion(path: Path, data: Mapping[str, tuple[Model, np.ndarray, int]], title: str):
    """Per model, the torsion (twist) of each vertebra as bars, regions shaded; ``data`` maps
    a model name to ``(model, twists, changes inside regions)``."""
    fig, axes = plt.subplots(
        1, len(data), figsize=(5.2 * len(data), 3.8), squeeze=False, sharey=True
    )
    for ax, (name, (model, twists, changes)) in zip(axes[0], data.items(), strict=True):
        regions = bone_regions(model)
        x = np.arange(len(regions))
        deg = np.degrees(twists)
        ax.bar(x, deg, color=[REGION_COLOURS[r] for r in regions], edgecolor="k", lw=0.5)
        _region_spans(ax, regions)
        ax.set_xticks(x, spine_bones(model), rotation=90, fontsize=7)
        ax.set_title(f"{name}: {changes} torsion direction change(s) inside a region", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].set_ylabel("torsion (deg, + to the left)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def drift(path: Path, series: Mapping[str, Mapping[str, Sequence[float]]], title: str) -> None:
    """Drift per cycle (log x), one panel per measure, one curve per model."""
    measures = list(next(iter(series.values())))
    fig, axes = plt.subplots(1, len(measures), figsize=(4.2 * len(measures), 3.8), squeeze=False)
    for ax, measure in zip(axes[0], measures, strict=True):
        for name, by_measure in series.items():
            values = np.asarray(by_measure[measure])
            cycles = np.arange(1, len(values) + 1)
            ax.semilogx(cycles, values, color=model_colour(name), label=name)
        ax.set_title(measure, fontsize=9)
        ax.set_xlabel("cycle")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("distance to cycle 1 at the same phase (rad)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def group_drift(path: Path, series: Mapping[str, Mapping[str, Sequence[float]]],
                title: str) -> None:
    """The whole-body drift split by joint group, stacked, per cycle (log x); one panel per
    model.  ``series``: model name to ``{"cycles": [...], group: [...], ...}``."""
    names = list(series)
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names), 3.8), squeeze=False,
                             sharey=True)
    for ax, name in zip(axes[0], names, strict=True):
        data = dict(series[name])
        cycles = np.asarray(data.pop("cycles"))
        ax.stackplot(cycles, *[np.asarray(v) for v in data.values()],
                     labels=[g.replace("_", " / ") for g in data], alpha=0.85)
        ax.set_xscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("cycle")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left")
    axes[0][0].set_ylabel("sum of bone rotation angles to cycle 1 (rad)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
