"""Calibration against the simulator: how often the belief's intervals hold the true pose.

After each attempt of an episode made with ``calibration=True`` (``probgrasp.episode``), the
record holds the belief's CDF at the truth per axis (``AttemptRecord.pit``). For a calibrated
belief it is uniform on [0, 1] over truths drawn from the prior, so the central 90% interval
(``0.05 <= u <= 0.95``) holds the truth in 90% of episodes and the 50% one in 50%. This module
summarises episodes into rows per object, uncertainty level, method, attempt and axis (coverage
with 95% Wilson intervals, a 10-bin histogram), counts the rows inside the target bands, and
writes the markdown table and the rank histograms.

An episode here is the dict ``Episode.to_dict()`` plus the trial's settings (``trial``), as
``probgrasp.runner.run_trials`` returns it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

AXES = ("x", "y", "theta")
BANDS = {90: (0.85, 0.95), 50: (0.45, 0.55)}  # the target: each x and y row's coverage inside its band


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def _cell(episode: dict) -> tuple[str, str, str]:
    trial = episode.get("trial", {})
    return episode["object"], trial.get("uncertainty", ""), episode["method"]


def _coverage(u: np.ndarray) -> dict:
    """``n`` and the share of the PITs ``u (n,)`` inside the central 90% and 50% intervals, with
    their Wilson intervals."""
    n = len(u)
    in90, in50 = int(((u >= 0.05) & (u <= 0.95)).sum()), int(((u >= 0.25) & (u <= 0.75)).sum())
    return {"n": n, "coverage90": in90 / n, "coverage90_ci": list(wilson(in90, n)), "coverage50": in50 / n, "coverage50_ci": list(wilson(in50, n))}


def coverage_rows(episodes: list[dict]) -> list[dict]:
    """Per (object, uncertainty, method, attempt, axis): ``n``, ``coverage90``/``coverage50`` with
    their Wilson intervals ``..._ci``, the PIT ``histogram`` (10 bins) and the PITs themselves."""
    rows = []
    for cell in sorted({_cell(e) for e in episodes}):
        mine = [e for e in episodes if _cell(e) == cell]
        attempts = max(len(e["attempts"]) for e in mine)
        for t in range(attempts):
            for axis in AXES:
                u = np.array([e["attempts"][t]["pit"][axis] for e in mine if len(e["attempts"]) > t and axis in e["attempts"][t]["pit"]])
                if len(u) == 0:
                    continue
                rows.append({"object": cell[0], "uncertainty": cell[1], "method": cell[2], "attempt": t + 1, "axis": axis, **_coverage(u),
                             "histogram": np.histogram(u, bins=10, range=(0, 1))[0].tolist(), "pit": u.tolist()})
    return rows


def coverage_by_approach(episodes: list[dict], axes: tuple[str, ...] = ("x", "y")) -> list[dict]:
    """``coverage_rows``' coverage of ``axes`` split by the approach of the attempt just made
    (``side``, ``top``): per (object, uncertainty, method, attempt, approach, axis) ``n`` and
    ``coverage90``/``coverage50`` with Wilson intervals. An update's sharpness can differ by the
    kind of grasp it read, and planners differ in which kinds they choose."""
    rows = []
    for cell in sorted({_cell(e) for e in episodes}):
        mine = [e for e in episodes if _cell(e) == cell]
        for t in range(max(len(e["attempts"]) for e in mine)):
            made = [e["attempts"][t] for e in mine if len(e["attempts"]) > t]
            for approach in sorted({a["grasp"]["approach"] for a in made}):
                for axis in axes:
                    u = np.array([a["pit"][axis] for a in made if a["grasp"]["approach"] == approach and axis in a["pit"]])
                    if len(u) == 0:
                        continue
                    rows.append({"object": cell[0], "uncertainty": cell[1], "method": cell[2], "attempt": t + 1, "approach": approach,
                                 "axis": axis, **_coverage(u)})
    return rows


def in_band(row: dict, level: int) -> bool:
    lo, hi = BANDS[level]
    return lo <= row[f"coverage{level}"] <= hi


def band_summary(rows: list[dict], axes: tuple[str, ...] = ("x", "y")) -> dict:
    """Per interval (90%, 50%), over the rows of ``axes``: how many coverages lie in the target band
    (``BANDS``), how many rows' 95% Wilson intervals exclude the nominal level, the rows that
    miss, and what a calibrated belief would give at the rows' sizes: the expected number in band
    and the probability that every row is (binomial, rows taken as independent). Keyed ``"90"``
    and ``"50"`` (as a JSON file reads back)."""
    from scipy.stats import binom

    out = {}
    chosen = [r for r in rows if r["axis"] in axes]
    for level, (lo, hi) in BANDS.items():
        p = level / 100
        inside = [binom.cdf(math.floor(hi * r["n"] + 1e-9), r["n"], p) - binom.cdf(math.ceil(lo * r["n"] - 1e-9) - 1, r["n"], p) for r in chosen]
        key = f"coverage{level}"
        out[str(level)] = {"rows": len(chosen), "in_band": sum(in_band(r, level) for r in chosen),
                      "ci_excludes_nominal": sum(not (r[f"{key}_ci"][0] <= p <= r[f"{key}_ci"][1]) for r in chosen),
                      "missed": [{k: r[k] for k in ("object", "uncertainty", "method", "attempt", "axis", "n", key, f"{key}_ci")}
                                 for r in chosen if not in_band(r, level)],
                      "calibrated_expected_in_band": float(sum(inside)), "calibrated_all_in_band": float(np.prod(inside)) if inside else 1.0}
    return out


def markdown(rows: list[dict], axes: tuple[str, ...] = ("x", "y")) -> str:
    """The coverage table, then the band counts over ``axes``."""
    lines = ["| object | uncertainty | method | attempt | axis | n | 90% interval holds truth | 95% CI | 50% interval holds truth | 95% CI |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['object']} | {r['uncertainty']} | {r['method']} | {r['attempt']} | {r['axis']} | {r['n']} | {r['coverage90']:.3f} | "
                     f"{r['coverage90_ci'][0]:.3f}-{r['coverage90_ci'][1]:.3f} | {r['coverage50']:.3f} | "
                     f"{r['coverage50_ci'][0]:.3f}-{r['coverage50_ci'][1]:.3f} |")
    lines.append("")
    for key, b in band_summary(rows, axes).items():
        level = int(key)
        lo, hi = BANDS[level]
        lines.append(f"{level}% intervals, {' and '.join(axes)}: {b['in_band']} of {b['rows']} rows in {lo:.0%}-{hi:.0%}, {b['ci_excludes_nominal']} "
                     f"whose 95% CI excludes {level}%; a calibrated belief at these sizes: {b['calibrated_expected_in_band']:.1f} "
                     f"in band expected, all in band with probability {b['calibrated_all_in_band']:.2f}.")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    """Rank histograms (the PIT's 10 bins, uniform when calibrated) per cell, axis and attempt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["object"], r["uncertainty"], r["method"], r["axis"]) for r in rows})
    attempts = sorted({r["attempt"] for r in rows})
    fig, axes = plt.subplots(len(panels), len(attempts), figsize=(2.6 * len(attempts), 1.9 * len(panels)), squeeze=False)
    for i, key in enumerate(panels):
        for j, t in enumerate(attempts):
            ax = axes[i, j]
            r = next((r for r in rows if (r["object"], r["uncertainty"], r["method"], r["axis"], r["attempt"]) == key + (t,)), None)
            if r is None:
                ax.axis("off")
                continue
            ax.bar(np.arange(10) / 10 + 0.05, np.array(r["histogram"]) / r["n"], width=0.09, color="tab:blue")
            ax.axhline(0.1, color="k", lw=0.8, ls="--")
            ax.set_ylim(0, max(0.3, max(r["histogram"]) / r["n"] * 1.1))
            ax.set_title(f"{' '.join(key)}, after {t}", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.suptitle("posterior CDF at the truth (uniform when calibrated)", fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
