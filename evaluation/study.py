"""The human study: the videos' key, and the Spearman correlation of people's ranks with PMI."""

from __future__ import annotations

import csv
from pathlib import Path

from evaluation.runs import AXES, RunResult


def write_study(results: list[RunResult], videos: dict, folder: Path) -> Path:
    """``key.csv`` (which video is which run, with its PMI) and ``rankings.csv``, the template
    people fill in: one row per video, grouped by scene, the rank column empty."""
    folder.mkdir(parents=True, exist_ok=True)
    by_task = {(r.scene, r.seed, r.backend): r for r in results}
    rows = sorted(((videos[t].name, by_task[t]) for t in videos if t in by_task),
                  key=lambda x: x[0])
    with open(folder / "key.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["video", "scene", "backend", "seed"] + [f"pmi_{a}" for a in AXES]
                   + ["wk_rms_z"])
        for name, r in rows:
            w.writerow([name, r.scene, r.backend, r.seed] + [r.pmi[a] for a in AXES]
                       + [r.ride.get("wk_rms_z")])
    with open(folder / "rankings.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "video", "rank"])
        for name, r in sorted(rows, key=lambda x: (x[1].scene, x[0])):
            w.writerow([r.scene, name, ""])
    return folder / "key.csv"


def spearman_table(path: str | Path, key: str | Path | None = None) -> list[dict]:
    """The paper's Table I from a CSV of people's stability rankings.

    Columns: ``group`` (one comparison, e.g. a participant and a scene), ``rank`` (the
    person's rank in the group, 1 = most stable) and either ``pmi_z``, ``pmi_roll``,
    ``pmi_pitch``, ``pmi_yaw`` of the run they ranked or ``video``, looked up in ``key``
    (``rca eval --videos`` writes both files).  Within each group the PMI values are ranked
    too; per axis the table gives Spearman's ρ between the two rankings over all groups and
    its p-value (scipy)."""
    from scipy.stats import rankdata, spearmanr

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if key is not None:
        with open(key, newline="") as f:
            runs = {r["video"]: r for r in csv.DictReader(f)}
        for i, r in enumerate(rows, 2):
            if r.get("video") not in runs:
                raise ValueError(f"{path}, line {i}: video {r.get('video')!r} is not in {key}")
            r.update({f"pmi_{a}": runs[r["video"]][f"pmi_{a}"] for a in AXES})
    need = {"group", "rank"} | {f"pmi_{a}" for a in AXES}
    if not rows or not need <= set(rows[0]):
        raise ValueError(f"{path}: needs the columns {sorted(need)}"
                         + ("" if key else " (or video, with --key)"))
    groups: dict[str, list[dict]] = {}
    for i, r in enumerate(rows, 2):
        try:
            groups.setdefault(r["group"], []).append(
                {"rank": float(r["rank"]), **{a: float(r[f"pmi_{a}"]) for a in AXES}})
        except ValueError as exc:
            raise ValueError(f"{path}, line {i}: {exc}") from None
    out = []
    for a in AXES:
        human, pmi = [], []
        for g in groups.values():
            human += list(rankdata([x["rank"] for x in g]))
            pmi += list(rankdata([x[a] for x in g]))
        r = spearmanr(human, pmi)
        out.append({"axis": a, "rho": float(r.statistic), "p": float(r.pvalue), "n": len(human)})
    return out
