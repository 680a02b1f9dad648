"""A sweep's plots (PNG through matplotlib's Agg canvas; no pyplot, so no backend is switched for the caller).

    azimuth_error.png   estimate minus truth against the true azimuth, per material (and elevation, when estimated)
    alpha.png           mean wiped area α (camera and true) per material and wiping mode
    alpha_grid.png      camera α per plate pose: one heat map per surface (material, or material/background),
                        true azimuth on x, true elevation on y, a fixed 0-100 % colour scale, the value in each cell
                        (the mean and count where trials share a cell); grey cells name how a trial that was not
                        ok ended (refused, failed, timeout, crashed), light grey ones say "no α" (ok, unscored);
                        "S" marks a safety stop, "*" a true force in its band for less than 95 % of the physics
                        steps; needs 2 or more true azimuths and elevations
    cross_lengths.png   the cross's horizontal arm length L against the viewpoint angle for one trial, when the
                        record carries `scan_frames` ({"viewpoint_azimuth_deg": [...], "L_h_px": [...], ...});
                        otherwise the per-frame mist F-scores the record does hold
    force.png           the contact-force trace with the 3-8 N band, when the record carries `force_trace`
                        ({"t_s": [...], "fn_n": [...]})

A plot whose data no record holds is skipped, with the reason returned.
"""

from __future__ import annotations

import math
import textwrap
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from wiper_sim.sweep.summary import FORCE_IN_BAND_GOOD_FRAC, status_class, trial_value

MATERIAL_COLOURS = {"mirror": "tab:blue", "glass": "tab:orange"}


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    if fig.get_layout_engine() is None:  # a figure made with layout="constrained" lays itself out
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


# --------------------------------------------------------------------------------------------- the alpha grid

ALPHA_CMAP = "viridis"
NOT_OK_GREY = "0.72"  # a cell none of whose trials ended ok
UNSCORED_GREY = "0.9"  # a cell whose ok trials scored no camera α
POSE_DECIMALS = 1  # true angles are grouped to 0.1 deg: the simulated truth carries float noise
GRID_PANELS_PER_ROW = 3


def outcome_word(status) -> str:
    """How a trial that was not ok ended, in one word: "refused" (the procedure declined), else its status class
    ("failed" for an error, "timeout", "crashed")."""
    return "refused" if str(status or "").startswith("refused") else status_class(status)


@dataclass
class GridCell:
    """The trials that share one (surface, true azimuth, true elevation) cell of alpha_grid.png."""

    alphas_pct: list[float] = field(default_factory=list)  # camera α (%) of its ok trials that scored it
    not_ok: Counter = field(default_factory=Counter)  # how its other trials ended: {"refused": n, ...}
    n_trials: int = 0
    safety_stop: bool = False  # any of its trials
    force_out_of_band: bool = False  # any of its trials in band for less than FORCE_IN_BAND_GOOD_FRAC

    def add(self, record: dict) -> None:
        self.n_trials += 1
        alpha = _num(record.get("alpha_pct"))
        if record.get("status") != "ok":
            self.not_ok[outcome_word(record.get("status"))] += 1
        elif alpha is not None:
            self.alphas_pct.append(alpha)
        self.safety_stop |= record.get("safety_stop") is True
        in_band = _num(record.get("force_in_band_frac_true"))
        self.force_out_of_band |= in_band is not None and in_band < FORCE_IN_BAND_GOOD_FRAC

    @property
    def mean_alpha_pct(self) -> float | None:
        return sum(self.alphas_pct) / len(self.alphas_pct) if self.alphas_pct else None

    def text(self) -> str:
        """Its mean α (else how its trials ended) with its marks; then, where several, the count; then the trials
        that were not ok beside ones that scored."""
        marks = ("S" if self.safety_stop else "") + ("*" if self.force_out_of_band else "")
        mean = self.mean_alpha_pct
        head = f"{mean:.1f}" if mean is not None else ", ".join(self.not_ok) if self.not_ok else "no α"
        lines = [f"{head} {marks}".strip()]
        if self.n_trials > 1:
            lines.append(f"n={self.n_trials}")
        if mean is not None and self.not_ok:
            lines.append(", ".join(f"+{n} {word}" for word, n in self.not_ok.items()))
        return "\n".join(lines)


def _pose_deg(value: Any) -> float | None:
    return None if _num(value) is None else round(_num(value), POSE_DECIMALS) + 0.0  # + 0.0: no "-0"


def grid_cells(records: list[dict], surfaces: list[str],
               poses: list[tuple[Any, Any]]) -> dict[str, dict[tuple[float, float], GridCell]]:
    """{surface: {(true azimuth deg, true elevation deg): GridCell}}; records without a pose are left out."""
    out: dict[str, dict[tuple[float, float], GridCell]] = {}
    for record, surface, (az, el) in zip(records, surfaces, poses):
        az, el = _pose_deg(az), _pose_deg(el)
        if az is not None and el is not None:
            out.setdefault(surface, {}).setdefault((az, el), GridCell()).add(record)
    return out


def _text_colour(rgba) -> str:
    luminance = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2]
    return "white" if luminance < 0.5 else "black"


def _draw_cell(ax, x: int, y: int, cell: GridCell, colours: ScalarMappable) -> None:
    mean = cell.mean_alpha_pct
    face = colours.to_rgba(mean) if mean is not None else NOT_OK_GREY if cell.not_ok else UNSCORED_GREY
    ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, facecolor=face, edgecolor="white", lw=1.5))
    ink = _text_colour(colours.to_rgba(mean)) if mean is not None else "black"
    ax.text(x, y, cell.text(), ha="center", va="center", fontsize=9, color=ink)


def _draw_panel(ax, title: str, cells: dict[tuple[float, float], GridCell], azimuths: list[float],
                elevations: list[float], colours: ScalarMappable) -> None:
    for (az, el), cell in cells.items():
        _draw_cell(ax, azimuths.index(az), elevations.index(el), cell, colours)
    ax.set_xlim(-0.5, len(azimuths) - 0.5)
    ax.set_ylim(-0.5, len(elevations) - 0.5)
    ax.set_xticks(range(len(azimuths)), [f"{a:g}" for a in azimuths])
    ax.set_yticks(range(len(elevations)), [f"{e:g}" for e in elevations])
    ax.tick_params(length=0)
    ax.set_xlabel("true azimuth (deg)")
    ax.set_ylabel("true elevation (deg)")
    n_ok = sum(len(c.alphas_pct) for c in cells.values())
    n = sum(c.n_trials for c in cells.values())
    ax.set_title(f"{title}: {n_ok} of {n} trials scored", fontsize=10)


def _grid_caption(band_label: str, width_in: float) -> str:
    """The legend of the cells' colours and marks, wrapped to a figure `width_in` inches wide (8 pt text)."""
    lines = ["cell: mean camera α (%) of its scored trials (n = its trials where several); grey: no trial ended ok, "
             "the cell says how (refused, failed, timeout, crashed); light grey \"no α\": ended ok, not scored; "
             "blank: no record",
             f"S: a safety stop (force or axis limit) in the cell;  *: true force in the {band_label} band for "
             f"less than {FORCE_IN_BAND_GOOD_FRAC:.0%} of the physics steps"]
    chars_per_line = max(40, int(15 * width_in))  # ~15 characters per inch at 8 pt, with a margin
    return "\n".join(textwrap.fill(line, chars_per_line) for line in lines)


def plot_alpha_grid(records: list[dict], surfaces: list[str], poses: list[tuple[Any, Any]], path: Path,
                    band_label: str = "3-8 N") -> tuple[Path | None, str]:
    """Camera α per true plate pose, a heat map per surface; skipped (None, why) unless the records span 2 or
    more true azimuths and 2 or more true elevations."""
    cells = grid_cells(records, surfaces, poses)
    azimuths = sorted({az for grid in cells.values() for az, _ in grid})
    elevations = sorted({el for grid in cells.values() for _, el in grid})
    if len(azimuths) < 2 or len(elevations) < 2:
        return None, (f"the records span {len(azimuths)} true azimuth(s) and {len(elevations)} true elevation(s); "
                      "a grid needs 2 or more of each")
    n_cols = min(len(cells), GRID_PANELS_PER_ROW)
    n_rows = math.ceil(len(cells) / n_cols)
    width_in = n_cols * (0.95 * len(azimuths) + 1.3) + 1.2
    fig = Figure(figsize=(width_in, n_rows * (0.6 * len(elevations) + 1.2) + 1.1), layout="constrained")
    colours = ScalarMappable(Normalize(0.0, 100.0), colormaps[ALPHA_CMAP])
    axes = [fig.add_subplot(n_rows, n_cols, i + 1) for i in range(len(cells))]
    for ax, (surface, grid) in zip(axes, sorted(cells.items())):
        _draw_panel(ax, surface, grid, azimuths, elevations, colours)
    fig.colorbar(colours, ax=axes, label="α camera (%)", shrink=0.9)
    fig.suptitle("wiped area α (camera) per true plate pose", fontsize=11)
    fig.supxlabel(_grid_caption(band_label, width_in), fontsize=8)
    return _save(fig, path), ""


def record_surface(plan, record: dict) -> str:
    """"mirror", or "glass/coffee" where a background is behind the plate."""
    material = record.get("material") or trial_value(plan, record, "plate.material")
    background = record.get("background") or trial_value(plan, record, "background")
    return str(material) if background in (None, "none") else f"{material}/{background}"


def record_true_pose(plan, record: dict) -> tuple[Any, Any]:
    """(azimuth, elevation) in deg: the record's truth, else its scenario's (a crashed trial records none)."""
    az, el = record.get("azimuth_true_deg"), record.get("elevation_true_deg")
    return (az if _num(az) is not None else trial_value(plan, record, "plate.azimuth_deg"),
            el if _num(el) is not None else trial_value(plan, record, "plate.elevation_deg"))


def _band_label(bands: list[tuple[float, float]]) -> str:
    """"3-8 N" where every trial shares its force band, else "trial's"."""
    distinct = set(bands)
    return f"{bands[0][0]:g}-{bands[0][1]:g} N" if len(distinct) == 1 else "trial's"


def write_plots(plan, records: list[dict], out: Path) -> tuple[list[str], dict[str, str]]:
    """Every plot the records allow, into `out`; returns (the files written, {plot: why skipped or partial})."""
    out = Path(out)
    modes = [str(trial_value(plan, r, "wipe.mode")) for r in records]
    bands = [(trial_value(plan, r, "wipe.band_min_n"), trial_value(plan, r, "wipe.band_max_n")) for r in records]
    results = {
        "azimuth_error.png": (plot_angle_errors(records, out / "azimuth_error.png"),
                              "no trial has both an estimate and a truth"),
        "alpha.png": (plot_alpha(records, modes, out / "alpha.png"), "no trial scored alpha"),
        "alpha_grid.png": plot_alpha_grid(records, [record_surface(plan, r) for r in records],
                                          [record_true_pose(plan, r) for r in records], out / "alpha_grid.png",
                                          _band_label(bands)),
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
