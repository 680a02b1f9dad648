"""What the wiping phase measured: the force trace (per control tick and per physics step), the scoring looks
and `WipingResult`, whose `record()` is the JSON-ready summary a trial's result.json carries.

Force statistics: the estimate per control tick (what the regulator sees) and the truth raw at every physics step
where the simulator gives the steps (sim/backend.py `contact_force_steps`), never filtered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wiper_sim.perception.ink import ink_scores
from wiper_sim.robot.interfaces import Frame

CONTACT_LOST_N = 0.2      # true F_n below this (per physics step, raw) is contact lost
CONTACT_PHASES = ("press", "stroke")  # the press is commanded: a step with no pad contact is a dropout


@dataclass
class ForceTrace:
    """Per control tick: time (s), phase, estimated F_n = -f_z (N), true F_n from the contacts (N, NaN if no truth),
    and `steady`: the stroke's index over its constant-speed part, -1 elsewhere.

    Per physics step (where the truth gives them, sim/backend.py `contact_force_steps`): time (s), the phase of the
    tick the step belongs to, the true pad-plate normal force (N) and `steady` as for the tick."""

    t_s: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    fn_est_n: list = field(default_factory=list)
    fn_true_n: list = field(default_factory=list)
    steady: list = field(default_factory=list)
    step_t_s: list = field(default_factory=list)
    step_phase: list = field(default_factory=list)
    step_fn_true_n: list = field(default_factory=list)
    step_steady: list = field(default_factory=list)

    def add(self, t: float, phase: str, est: float, true: float, steady: int = -1) -> None:
        for column, value in ((self.t_s, t), (self.phase, phase), (self.fn_est_n, est), (self.fn_true_n, true),
                              (self.steady, steady)):
            column.append(value)

    def add_steps(self, steps: np.ndarray, phase: str, steady: int = -1) -> None:
        """Physics steps (N, 2): (time s, true F_n N), all belonging to one tick of `phase`."""
        steps = np.asarray(steps, dtype=float).reshape(-1, 2)
        self.step_t_s += steps[:, 0].tolist()
        self.step_fn_true_n += steps[:, 1].tolist()
        self.step_phase += [phase] * len(steps)
        self.step_steady += [steady] * len(steps)

    def arrays(self, phase: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sel = np.array([phase is None or p == phase for p in self.phase], dtype=bool)
        return tuple(np.asarray(x, dtype=float)[sel] for x in (self.t_s, self.fn_est_n, self.fn_true_n))

    def true_samples(self, phases=("stroke",)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(time s, true F_n N, steady index) per physics step in `phases`, or per tick where no steps were given."""
        steps = bool(self.step_t_s)
        t, f, ph, st = ((self.step_t_s, self.step_fn_true_n, self.step_phase, self.step_steady) if steps else
                        (self.t_s, self.fn_true_n, self.phase, self.steady))
        sel = np.isin(np.asarray(ph, dtype=object), list(phases))
        return np.asarray(t, float)[sel], np.asarray(f, float)[sel], np.asarray(st, int)[sel]


def sawtooth_std_n(force_n: np.ndarray, t_s: np.ndarray, steady: np.ndarray) -> float | None:
    """The largest over the strokes of the force's standard deviation (N) about a line fitted to it in time over the
    stroke's constant-speed part (`steady`: the stroke's index, -1 elsewhere), i.e. beside the slow drift."""
    stds = []
    for sel in (steady == k for k in np.unique(steady[steady >= 0])):
        t, f = t_s[sel] - t_s[sel].mean(), force_n[sel] - force_n[sel].mean()
        stds += [float(np.std(f - t * np.dot(t, f) / max(np.dot(t, t), 1e-12)))] if sel.sum() >= 3 else []
    return max(stds) if stds else None


@dataclass
class Look:
    """One scoring photo: the frame, the ink mask, the ROI (x0, y0, x1, y1) px and its ink pixel count."""

    frame: Frame
    mask: np.ndarray
    roi: tuple[int, int, int, int]
    n_px: int


@dataclass
class WipingResult:
    """Everything the wiping phase did and measured; `record()` is the JSON-ready summary."""

    mode: str
    band_n: tuple[float, float]
    force_limit_n: float
    a_initial_mm2: float
    initial: Look
    final: Look | None = None
    looks: list = field(default_factory=list)
    trace: ForceTrace = field(default_factory=ForceTrace)
    strokes: int = 0
    extra_strokes: int = 0
    safety_stop: bool = False
    safety_reason: str | None = None
    sim_time_s: float = 0.0
    alpha_true_pct: float | None = None
    stroke_lines_mm: list = field(default_factory=list)
    contact_depth_mm: float | None = None
    min_blueness: float | None = None
    control: str = "cartesian_impedance"
    scoring_view: dict = field(default_factory=dict)  # poses.scoring_views: up_deg, side_deg, distance_mm, travel
    scoring_views_refused: list = field(default_factory=list)  # the candidates before it, each with its reason
    normal_reestimates_stage: list = field(default_factory=list)  # the touch probes: the plane's normals from contact
    lines_refused: list = field(default_factory=list)  # closed loop: planned lines out of reach, with the reason
    wiper_roll: dict = field(default_factory=lambda: {"wiper_roll_deg": 0.0})  # and its margins: trial/wrist.py
    # force.calibrate_gain or a stated map (trial/force_calibration.py): the estimate's map and its source; empty
    # where the estimate is used as the stack gives it (the twin and iiwa_stack profiles)
    force_calibration: dict = field(default_factory=dict)
    # Wall seconds: "wipe" from the first look through the strokes and the retract, "score" the final look
    # (from the last `wipe: look` report) and the true α.
    wall_s: dict = field(default_factory=dict)

    @property
    def alpha_pct(self) -> float | None:
        ok = self.final is not None and self.initial.n_px > 0
        return ink_scores(self.initial.n_px, self.final.n_px, self.a_initial_mm2).alpha_pct if ok else None

    def force_stats(self) -> dict:
        """Force statistics over the strokes (the tool is meant to be on the plate): the estimate per control tick
        (what the regulator sees) and the truth raw, per physics step where the truth gives the steps (else per
        tick), never filtered. `contact_dropout_frac_true`: the share of press and stroke steps with no pad-plate
        contact force at all; `force_sawtooth_std_n`: see `sawtooth_std_n`."""
        _, est, true = self.trace.arrays("stroke")
        lo, hi = self.band_n
        out = {"stroke_ticks": int(est.size)}
        none_true = dict.fromkeys(("force_in_band_frac_true", "force_max_true_n", "force_mean_true_n",
                                   "contact_lost_frac_true", "contact_dropout_frac_true", "force_sawtooth_std_n",
                                   "true_force_samples"))
        if est.size == 0:
            return out | {"force_in_band_frac": None, "force_max_n": None, "force_mean_n": None} | none_true
        out |= {"force_in_band_frac": float(np.mean((est >= lo) & (est <= hi))),
                "force_max_n": float(est.max()), "force_mean_n": float(est.mean()),
                "force_min_n": float(est.min())}
        t, f, steady = self.trace.true_samples(("stroke",))
        _, f_contact, _ = self.trace.true_samples(CONTACT_PHASES)
        if f.size == 0 or not np.isfinite(f).all():
            return out | none_true
        out |= {"force_in_band_frac_true": float(np.mean((f >= lo) & (f <= hi))),
                "force_max_true_n": float(f.max()), "force_mean_true_n": float(f.mean()),
                "contact_lost_frac_true": float(np.mean(f < CONTACT_LOST_N)),
                "contact_dropout_frac_true": float(np.mean(f_contact <= 0.0)),
                "force_sawtooth_std_n": sawtooth_std_n(f, t, steady),
                "true_force_samples": "physics_step" if self.trace.step_t_s else "control_tick"}
        return out

    def record(self) -> dict:
        a_unwiped = (ink_scores(self.initial.n_px, self.final.n_px, self.a_initial_mm2).a_unwiped_mm2
                     if self.final is not None and self.initial.n_px > 0 else None)
        alpha = self.alpha_pct
        diff = None if alpha is None or self.alpha_true_pct is None else abs(alpha - self.alpha_true_pct)
        dt = np.diff(self.trace.arrays("stroke")[0])
        out = {"wipe_mode": self.mode, "wipe_control": self.control, "alpha_pct": alpha,
               "alpha_true_pct": self.alpha_true_pct, "alpha_camera_vs_true_abs_diff_pct": diff,
               "n_initial_px": int(self.initial.n_px), "n_final_px": None if self.final is None else
               int(self.final.n_px), "a_unwiped_mm2": a_unwiped, "strokes": int(self.strokes),
               "extra_strokes": int(self.extra_strokes), "safety_stop": bool(self.safety_stop),
               "safety_reason": self.safety_reason, "wipe_sim_time_s": float(self.sim_time_s),
               "contact_time_s": float(np.sum(dt[dt < 0.1])) + (float(np.median(dt)) if dt.size else 0.0),
               "contact_depth_mm": self.contact_depth_mm, "ink_min_blueness_dn": self.min_blueness,
               "scoring_view": self.scoring_view, "normal_reestimates_stage": self.normal_reestimates_stage,
               "lines_refused": self.lines_refused, "scoring_views_refused": self.scoring_views_refused,
               "camera_alpha_history_pct": [ink_scores(self.initial.n_px, lk.n_px, self.a_initial_mm2).alpha_pct
                                            for lk in self.looks] if self.initial.n_px > 0 else []}
        out |= self.wiper_roll
        out |= self.force_calibration
        out |= self.force_stats()
        return out
