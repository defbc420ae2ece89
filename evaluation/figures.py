"""The evaluation's pictures: each scene's trajectories from above, and the PMI bars."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluation.runs import AXES, RunResult


def colour(backend: str) -> tuple[int, int, int]:
    """The backend's colour (BGR) from the registry: the paper's RCA blue, semantic red, 3-D
    green."""
    from services.terrain.backends import registry

    reg = registry().get(backend)
    return reg.colour if reg else (255, 0, 255)


def draw_trajectories(results: list[RunResult], out: Path, scenes: dict) -> None:
    """Top-down trajectories per scene, the first seed of each backend."""
    import cv2

    from services.sim.core import SimCore
    from services.sim.snapshot import top_down
    from shared.config import load_config

    for name, scene in scenes.items():
        core = SimCore(scene, load_config(env={}), seed=0, render=False)
        first = min(x.seed for x in results if x.scene == name)
        paths = {r.backend: r.trajectory for r in results if r.scene == name and r.seed == first}
        img = top_down(core, paths, [colour(b) for b in paths])
        y = 20
        for b in paths:
            cv2.putText(img, b, (10, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour(b), 2, cv2.LINE_AA)
            y += 22
        cv2.imwrite(str(out / f"{name}.png"), img)


def draw_pmi(table: dict, backends: list[str], out: Path) -> None:
    """PMI per axis, normalised per scene across backends (the paper's PMI figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(table)
    fig, axes = plt.subplots(1, len(AXES), figsize=(4 * len(AXES), 3.4), sharey=True)
    width = 0.8 / max(1, len(backends))
    for ax, a in zip(axes, AXES):
        for i, b in enumerate(backends):
            vals = []
            for s in names:
                top = max(table[s][x][f"pmi_{a}"][0] for x in table[s])
                vals.append(table[s][b][f"pmi_{a}"][0] / top if b in table[s] and top else 0)
            ax.bar(np.arange(len(names)) + i * width, vals, width, label=b,
                   color=np.array(colour(b)[::-1]) / 255)
        ax.set_xticks(np.arange(len(names)) + width * (len(backends) - 1) / 2)
        ax.set_xticklabels([s.split("_")[0] for s in names])
        ax.set_title(f"PMI {a} (normalised)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "pmi.png", dpi=90)
    plt.close(fig)
