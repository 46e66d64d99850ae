"""Pictures people look at: sample previews and loss curves (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def part_colours() -> np.ndarray:
    """(24, 3) distinct colours, one per body part."""
    plt = _plt()
    cmap = plt.get_cmap("tab20")
    extra = plt.get_cmap("Dark2")
    return np.array([cmap(i % 20)[:3] if i < 20 else extra(i - 20)[:3] for i in range(24)])


def show_sample(points: np.ndarray, parts: np.ndarray, out: str | Path, title: str = "") -> None:
    """Front and side views of surface points coloured by part label."""
    plt = _plt()
    colours = part_colours()[parts]
    fig, axes = plt.subplots(1, 2, figsize=(8, 5))
    for ax, (a, b, name) in zip(axes, ((0, 2, "front (X-Z)"), (1, 2, "side (Y-Z)")), strict=True):
        order = np.argsort(points[:, 1] if a == 0 else -points[:, 0])  # painter's order
        ax.scatter(points[order, a], points[order, b], c=colours[order], s=1.5, linewidths=0)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
        if a == 0:
            ax.invert_xaxis()  # the body faces -Y: seen from the front its left is on the right
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def loss_curves(columns: dict[str, np.ndarray], steps: np.ndarray, out: str | Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, values in columns.items():
        values = np.asarray(values, dtype=float)
        if np.all(~np.isfinite(values)) or np.nanmax(np.abs(values)) == 0:
            continue
        ax.plot(steps, np.abs(values), label=name, linewidth=1)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss term (unweighted)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
