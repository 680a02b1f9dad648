"""Pictures of a trial: the misted cross as perception saw it, L against the viewpoint, the force trace.

Sweeps draw their own plots (sweep/plots.py); videos are made by report/video.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np



def save_png(path: Path, image: np.ndarray) -> Path:
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, image)
    return path


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_cross_lengths(outcome, path: Path) -> Path | None:
    """Measured horizontal and vertical arm lengths (mm on the nominal plane) against the viewpoint azimuth."""
    from wiper_sim.perception.normal import viewpoint_angles

    vapor = outcome.vapor
    if vapor is None or not vapor.analyses:
        return None
    stage = outcome.world_T_stage
    rows = []
    for a in vapor.analyses:
        if not a.measurement.valid:
            continue
        az, el = viewpoint_angles(a.frame.world_T_cam, stage)
        rows.append((np.rad2deg(az), np.rad2deg(el), a.measurement.L_h_mm, a.measurement.L_v_mm))
    if not rows:
        return None
    rows = np.array(rows, dtype=float)
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    ax.plot(rows[:, 0], rows[:, 2], ".", label="L horizontal arm")
    ax.plot(rows[:, 0], rows[:, 3], ".", label="L vertical arm")
    for name, est, style in (("paper", vapor.estimate_paper, "--"), ("model", vapor.estimate_model, "-")):
        if est.valid:
            ax.axvline(np.rad2deg(est.azimuth_rad), ls=style, color="k", lw=1, label=f"{name} estimate")
    ax.set_xlabel("viewpoint azimuth (deg)")
    ax.set_ylabel("arm length on the plate (mm)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save_figure(plt, fig, path)


MAX_PLOT_POINTS = 20000  # the per-step true force is decimated to at most this many points, for plotting only


def plot_force_trace(outcome, path: Path) -> Path | None:
    """F_n against time with the band: the estimate from the joint torques per control tick, and the true pad-plate
    contact force at every physics step (per tick where the truth gave no steps)."""
    wiping = outcome.wiping
    if wiping is None or not wiping.trace.t_s:
        return None
    trace = wiping.trace
    t, est = (np.asarray(x, dtype=float) for x in (trace.t_s, trace.fn_est_n))
    per_step = bool(trace.step_t_s)
    t_true, true = (np.asarray(x, dtype=float) for x in ((trace.step_t_s, trace.step_fn_true_n) if per_step
                                                          else (trace.t_s, trace.fn_true_n)))
    every = max(1, int(np.ceil(t_true.size / MAX_PLOT_POINTS)))
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6.4, 3.2), dpi=120)
    lo, hi = wiping.band_n
    ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label=f"band {lo:g}-{hi:g} N")
    ax.axhline(wiping.force_limit_n, color="tab:red", lw=1, ls="--", label="safety limit")
    label = "true contact force, per physics step" if per_step else "true contact force, per tick"
    ax.plot(t_true[::every] - t[0], true[::every], lw=0.6, color="0.5", label=label + (
        f" (every {every})" if every > 1 else ""))
    ax.plot(t - t[0], est, lw=1.0, label="estimated F_n (joint torques), per tick")
    ax.set_xlabel("time in the wiping phase (s)")
    ax.set_ylabel("F_n (N)")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return _save_figure(plt, fig, path)


def overlay_mask(image: np.ndarray, mask: np.ndarray, colour=(255, 220, 0)) -> np.ndarray:
    """The image with the mask's outline drawn on it."""
    import cv2

    out = image.copy()
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, colour, 2)
    return out


def trial_pictures(outcome, out: Path) -> list[Path]:
    """What a user wants to look at after a trial: the misted cross as segmented, L(viewpoint), the forces."""
    out = Path(out)
    written = []
    vapor = outcome.vapor
    if vapor is not None and vapor.analyses:
        best = max(vapor.analyses, key=lambda a: int(a.mask.sum()))
        written.append(save_png(out / "scan_frame.png", overlay_mask(best.frame.image, best.mask)))
    for fn, name in ((plot_cross_lengths, "cross_lengths.png"), (plot_force_trace, "force_trace.png")):
        path = fn(outcome, out / name)
        if path is not None:
            written.append(path)
    return written
