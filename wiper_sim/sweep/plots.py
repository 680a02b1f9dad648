"""A sweep's plots (PNG through matplotlib's Agg canvas; no pyplot, so no backend is switched for the caller).

    azimuth_error.png   estimate minus truth against the true azimuth, per material (and elevation, when estimated)
    alpha.png           mean wiped area α (camera and true) per material and wiping mode
    cross_lengths.png   the cross's horizontal arm length L against the viewpoint angle for one trial, when the
                        record carries `scan_frames` ({"viewpoint_azimuth_deg": [...], "L_h_px": [...], ...});
                        otherwise the per-frame mist F-scores the record does hold
    force.png           the contact-force trace with the 3-8 N band, when the record carries `force_trace`
                        ({"t_s": [...], "fn_n": [...]})

A plot whose data no record holds is skipped, with the reason returned.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from wiper_sim.sweep.summary import trial_value

MATERIAL_COLOURS = {"mirror": "tab:blue", "glass": "tab:orange"}


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _wrap(x: float) -> float:
    return (x + 180.0) % 360.0 - 180.0


def _errors(records: list[dict], axis: str) -> dict[str, tuple[list, list]]:
    out: dict[str, tuple[list, list]] = {}
    for r in records:
        est, true = _num(r.get(f"{axis}_est_deg")), _num(r.get(f"{axis}_true_deg"))
        if est is None or true is None:
            continue
        xs, ys = out.setdefault(str(r.get("material")), ([], []))
        xs.append(true)
        ys.append(_wrap(est - true))
    return out


def plot_angle_errors(records: list[dict], path: Path) -> Path | None:
    """Estimation error against the true angle, one colour per material; None when nothing was estimated."""
    axes_data = [(axis, _errors(records, axis)) for axis in ("azimuth", "elevation")]
    axes_data = [(a, d) for a, d in axes_data if d and (a == "azimuth" or any(
        any(abs(y) > 0 for y in ys) or len(set(xs)) > 1 for xs, ys in d.values()))]
    if not axes_data:
        return None
    fig = Figure(figsize=(5.5 * len(axes_data), 4))
    for i, (axis, data) in enumerate(axes_data, 1):
        ax = fig.add_subplot(1, len(axes_data), i)
        for material, (xs, ys) in sorted(data.items()):
            rmse = math.sqrt(sum(y * y for y in ys) / len(ys))
            ax.scatter(xs, ys, label=f"{material} (RMSE {rmse:.1f}°, n={len(ys)})",
                       color=MATERIAL_COLOURS.get(material), alpha=0.8)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel(f"true {axis} (deg)")
        ax.set_ylabel(f"{axis} error, estimate - true (deg)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_alpha(records: list[dict], modes: list[str], path: Path) -> Path | None:
    """Mean α (camera) and α (true) with their spread, per material and wiping mode."""
    groups: dict[tuple, dict[str, list]] = {}
    for r, mode in zip(records, modes):
        g = groups.setdefault((str(r.get("material")), mode), {"alpha_pct": [], "alpha_true_pct": []})
        for key in g:
            if _num(r.get(key)) is not None:
                g[key].append(_num(r.get(key)))
    groups = {k: v for k, v in groups.items() if v["alpha_pct"] or v["alpha_true_pct"]}
    if not groups:
        return None
    fig = Figure(figsize=(max(4.0, 1.4 * len(groups) + 2), 4))
    ax = fig.add_subplot(1, 1, 1)
    labels = [f"{m}\n{mode}" for m, mode in groups]
    for offset, key, name in ((-0.2, "alpha_pct", "α camera"), (0.2, "alpha_true_pct", "α true")):
        means = [_stat(g[key])[0] for g in groups.values()]
        stds = [_stat(g[key])[1] for g in groups.values()]
        ax.bar([i + offset for i in range(len(groups))], means, width=0.4, yerr=stds, capsize=3, label=name)
    ax.set_xticks(range(len(groups)), labels)
    ax.set_ylabel("wiped area α (%)")
    ax.set_ylim(0, 100)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def _stat(values: list[float]) -> tuple[float, float]:
    if not values:
        return 0.0, 0.0
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))


def plot_cross_lengths(records: list[dict], path: Path) -> tuple[Path | None, str]:
    """L against the viewpoint angle for the first trial that has per-frame data (else its frame F-scores)."""
    for r in records:
        frames = r.get("scan_frames")
        if isinstance(frames, dict) and frames.get("L_h_px") and frames.get("viewpoint_azimuth_deg"):
            fig = Figure(figsize=(6, 4))
            ax = fig.add_subplot(1, 1, 1)
            xs, ys = frames["viewpoint_azimuth_deg"], frames["L_h_px"]
            ax.plot(xs, [_num(y) if _num(y) is not None else math.nan for y in ys], "o-", ms=3)
            ax.set_xlabel("viewpoint azimuth (deg)")
            ax.set_ylabel("horizontal arm length L (px)")
            ax.set_title(f"{r.get('trial_name')} (true azimuth {r.get('azimuth_true_deg')}°)", fontsize=9)
            ax.grid(alpha=0.3)
            return _save(fig, path), ""
    for r in records:
        scores = r.get("frame_fscores")
        if isinstance(scores, list) and scores:
            fig = Figure(figsize=(6, 4))
            ax = fig.add_subplot(1, 1, 1)
            ax.plot(range(len(scores)), scores, "o-", ms=3)
            ax.set_xlabel("scan frame")
            ax.set_ylabel("mist mask F-score")
            ax.set_ylim(0, 1)
            ax.set_title(f"{r.get('trial_name')}: no per-frame L in the record; mist F-score per frame", fontsize=9)
            ax.grid(alpha=0.3)
            return _save(fig, path), "records carry no scan_frames (L per viewpoint); plotted frame F-scores"
    return None, "records carry neither scan_frames (L per viewpoint) nor frame_fscores"


def plot_force(records: list[dict], bands: list[tuple[float, float]], path: Path) -> tuple[Path | None, str]:
    """The first trial's force trace with its band, when a record carries one."""
    for r, (lo, hi) in zip(records, bands):
        trace = r.get("force_trace")
        if isinstance(trace, dict) and trace.get("t_s") and trace.get("fn_n"):
            fig = Figure(figsize=(7, 3.5))
            ax = fig.add_subplot(1, 1, 1)
            ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label=f"band {lo:g}-{hi:g} N")
            ax.plot(trace["t_s"], [_num(v) if _num(v) is not None else math.nan for v in trace["fn_n"]], lw=0.8,
                    label="F_n")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("normal force F_n (N)")
            ax.set_title(str(r.get("trial_name")), fontsize=9)
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            return _save(fig, path), ""
    return None, "records carry no force_trace"


def write_plots(plan, records: list[dict], out: Path) -> tuple[list[str], dict[str, str]]:
    """Every plot the records allow, into `out`; returns (the files written, {plot: why skipped or partial})."""
    out = Path(out)
    modes = [str(trial_value(plan, r, "wipe.mode")) for r in records]
    bands = [(trial_value(plan, r, "wipe.band_min_n"), trial_value(plan, r, "wipe.band_max_n")) for r in records]
    results = {
        "azimuth_error.png": (plot_angle_errors(records, out / "azimuth_error.png"),
                              "no trial has both an estimate and a truth"),
        "alpha.png": (plot_alpha(records, modes, out / "alpha.png"), "no trial scored alpha"),
        "cross_lengths.png": plot_cross_lengths(records, out / "cross_lengths.png"),
        "force.png": plot_force(records, bands, out / "force.png"),
    }
    made, notes = [], {}
    for name, (path, why) in results.items():
        if path is not None:
            made.append(str(path))
        if why and (path is None or name == "cross_lengths.png"):
            notes[name] = why
    return made, notes
