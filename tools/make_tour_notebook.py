"""Write notebooks/tour.ipynb (the tests execute it). Run: python tools/make_tour_notebook.py"""

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

CELLS = [
    ("md", """# A tour of wiper_sim

One trial of the Active Vapor wiper on the twin — spray a cross of mist on a mirror, scan it along an arc, estimate
the plate's normal, wipe the ink off while holding 3-8 N — then its frames, and a small sweep with its plots.
Everything below runs offscreen on a CPU in a few minutes."""),
    ("code", """import os
os.environ.setdefault("MUJOCO_GL", "egl")
from pathlib import Path
import json, tempfile
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from wiper_sim.config import load_scenario

REPO = Path.cwd() if (Path.cwd() / "scenarios").is_dir() else Path.cwd().parent
OUT = Path(tempfile.mkdtemp(prefix="wiper_tour_"))"""),
    ("md", """## One trial

The scenario is the paper's mirror set-up, turned 20° in azimuth, with a smaller camera and one wiping round trip to
keep the tour quick. `run_trial` returns the result record and the objects behind it."""),
    ("code", """from wiper_sim.app.twin import run_trial

scenario = load_scenario(REPO / "scenarios/paper_mirror.yaml",
                         ["plate.azimuth_deg=20", "camera.width=640", "camera.height=360", "wipe.round_trips=1"])
outcome = run_trial(scenario)
record = outcome.record
print(json.dumps({k: record[k] for k in ["status", "azimuth_true_deg", "azimuth_est_deg", "normal_error_deg",
                                         "mist_fscore", "alpha_pct", "alpha_true_pct", "force_in_band_frac",
                                         "sim_time_s", "wall_time_s"]}, indent=1, default=float))
assert record["status"] == "ok", record["status"]"""),
    ("md", """## What the gripper camera saw

The mist-free reference, a scan frame with the segmented misted area outlined, and the measured arm lengths
against the viewpoint: the horizontal arm looks longest where the camera is square to the plate."""),
    ("code", """from wiper_sim.report.pictures import overlay_mask, plot_cross_lengths, plot_force_trace

vapor = outcome.vapor
best = max(vapor.analyses, key=lambda a: int(a.mask.sum()))
fig, axes = plt.subplots(1, 2, figsize=(10, 3))
axes[0].imshow(vapor.reference.image); axes[0].set_title("reference (no mist)")
axes[1].imshow(overlay_mask(best.frame.image, best.mask)); axes[1].set_title("scan frame, misted area outlined")
for ax in axes: ax.axis("off")
plt.show()
print(plot_cross_lengths(outcome, OUT / "cross_lengths.png"))
print(plot_force_trace(outcome, OUT / "force_trace.png"))"""),
    ("md", """## A small sweep

`plan_sweep` expands a scenario's `sweep:` block and validates every trial before anything runs; `run_sweep` runs
them (a process pool here; `ray_address=...` for a cluster), appends one row per trial to `results.csv`, resumes if
run again, and writes `summary.json` and plots."""),
    ("code", """from wiper_sim.sweep import plan_sweep, run_sweep

plan = plan_sweep(REPO / "scenarios/tour_small.yaml")
print(len(plan.trials), "trials:", [t.name for t in plan.trials])
result = run_sweep(plan, OUT / "sweep", workers=1)
summary = json.loads((OUT / "sweep" / "summary.json").read_text())
print(json.dumps(summary.get("overall", summary), indent=1, default=float)[:1500])
print(sorted(p.name for p in (OUT / "sweep").glob("*.png")))"""),
]


def build() -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.cells = [new_markdown_cell(src) if kind == "md" else new_code_cell(src) for kind, src in CELLS]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def main(out: str = "notebooks/tour.ipynb") -> int:
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(build(), out)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
