"""Regression of normal-estimation accuracy on the twin's rendered frames (default test run, not slow).

Two cases of the paper's protocol, each a full Active Vapor phase on the twin (approach, dry reference scan, spray,
arc scan at 50 mm/s, segmentation, cross measurement, both estimators), ~25-40 s each on one core:
mirror at azimuth +20 deg and glass at azimuth -20 deg, seed 0.

Bound: the model-based estimator's azimuth error <= 1.0 deg and normal-angle error <= 1.5 deg. Measured on these
two cases when the bound was set (benchmarks/results/estimation.json has the whole protocol): azimuth errors of
about 0.1-0.3 deg, normal-angle errors under 0.5 deg, with a fitted 1-sigma of 0.1-0.4 deg. A change that biases the
fit (a wrong plane, a wrong pose or intrinsics convention, a segmentation that lets the background into the
texture) moves the azimuth by degrees: 1 mm of plane offset alone gives ~2.5 deg, a 3 % focal-length error ~3 deg.
The paper's estimator is reported (printed) but not bound: at +20 deg its maximum sits at the scan's edge.
"""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

AZ_BOUND_DEG = 1.0
NORMAL_BOUND_DEG = 1.5

CASES = [("mirror", 20.0, 0), ("glass", -20.0, 0)]


def _run(material: str, azimuth: float, seed: int):
    import cv2

    cv2.setNumThreads(1)
    from wiper_sim.config import load_scenario
    from wiper_sim.geometry import angle_between_deg
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.active_vapor import run_active_vapor
    from wiper_sim.trial.devices import Devices

    scenario = load_scenario(None, [f"plate.material={material}", f"plate.azimuth_deg={azimuth}", f"seed={seed}"])
    backend = SimBackend(scenario, with_ink=False)
    try:
        devices = Devices(backend.arm, backend.humidifier, backend.camera, backend.clock)
        result = run_active_vapor(devices, scenario, backend.world.cell.world_T_stage)
        truth = backend.truth.normal_stage()
        model, paper = result.estimate_model, result.estimate_paper
        normal_err = angle_between_deg(model.normal, truth) if model.valid else float("nan")
        return result, model, paper, normal_err
    finally:
        backend.close()


@pytest.mark.parametrize("material,azimuth,seed", CASES)
def test_model_estimator_accuracy_on_rendered_scan(material, azimuth, seed):
    result, model, paper, normal_err = _run(material, azimuth, seed)
    paper_txt = f"{paper.azimuth_deg - azimuth:+.2f} deg" if paper.valid else f"invalid ({paper.reason})"
    print(f"\n{material} az {azimuth:+.0f} seed {seed}: model az error {model.azimuth_deg - azimuth:+.2f} deg, "
          f"el {model.elevation_deg:+.2f} deg, normal {normal_err:.2f} deg, 1-sigma {model.uncertainty_deg:.2f} deg, "
          f"{model.details.get('pairs')} pairs; paper estimator {paper_txt}")
    assert model.valid, model.reason
    assert abs(model.azimuth_deg - azimuth) <= AZ_BOUND_DEG
    assert normal_err <= NORMAL_BOUND_DEG
    # The fit's own uncertainty must not claim more than the bound allows, and must be finite.
    assert 0.0 < model.uncertainty_deg < 2.0
    assert np.isfinite(model.details["plane_offset_mm"]) and abs(model.details["plane_offset_mm"]) < 2.0
    # Most frames of a 50 mm/s scan see the cross.
    assert sum(a.measurement.centre_px is not None for a in result.analyses) >= 0.6 * len(result.analyses)
