"""Regression of normal-estimation accuracy on the twin's rendered frames (default test run, not slow).

Two cases of the paper's protocol (and one steep plate beyond it), each a full Active Vapor phase on the twin (approach, dry reference scan, spray,
arc scan at 50 mm/s, segmentation, cross measurement, both estimators), ~25-40 s each on one core:
mirror at azimuth +20 deg and glass at azimuth -20 deg, seed 0.

Bound: the model-based estimator's azimuth error <= 1.0 deg and normal-angle error <= 1.5 deg. Measured by the
full benchmark (benchmarks/results/estimation.json, 18 paper-protocol runs): azimuth RMSE 0.14 deg (mirror) and
0.04 deg (glass), the worst single run 0.29 deg (mirror -20, seed 1); these two cases: +0.04 deg (mirror +20) and
-0.07 deg (glass -20), normal-angle errors under 0.15 deg, fitted 1-sigma 0.05-0.25 deg. So the bound is ~3x the
worst error seen, yet tight enough that a change that biases the fit fails: without the plane-offset term the
0.25 mm that the mist sits in front of the plate face gives 0.5-0.9 deg, 1 mm of plane offset ~2.5 deg, a 3 %
focal-length error ~3 deg, a segmentation that lets the background into the texture degrees more.
The paper's estimator is reported (printed) but not bound: its azimuth RMSE is ~11 deg on the twin (the L maximum
is flat and the far arm fades), and its maximum often sits at the scan's edge.
"""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

AZ_BOUND_DEG = 1.0
NORMAL_BOUND_DEG = 1.5

CASES = [("mirror", 20.0, 0), ("glass", -20.0, 0)]


def _run(material: str, azimuth: float, seed: int, *extra: str):
    import cv2

    cv2.setNumThreads(1)
    from wiper_sim.config import load_scenario
    from wiper_sim.geometry import angle_between_deg
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.active_vapor import run_active_vapor
    from wiper_sim.robot.devices import Devices

    scenario = load_scenario(None, [f"plate.material={material}", f"plate.azimuth_deg={azimuth}", f"seed={seed}",
                                    *extra])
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


def test_steep_plate_whose_mist_is_mostly_a_blob():
    """Glass at +40 deg over a photo, sprayed from the paper's 100 mm: the far half-arms are out of range and
    most frames show a blob, not a cross (measured: 103 blobs and 5 crosses in 108 frames). The blobs' grain still
    gives the normal (measured +0.12 deg azimuth, 0.13 deg normal; the wide sweep's run with the elevation scan
    +0.02 deg); before they were used the estimator refused such scans for want of frame pairs."""
    result, model, _, normal_err = _run("glass", 40.0, 13, "background=rocket")
    blobs = sum(a.measurement.centre_px is None and a.measurement.mist_visible for a in result.analyses)
    print(f"\nglass az +40 seed 13: model az error {model.azimuth_deg - 40.0:+.2f} deg, normal {normal_err:.2f} deg, "
          f"{blobs} blob frames of {len(result.analyses)}, {model.details.get('frames_with_cross')} with a cross")
    assert blobs >= 0.3 * len(result.analyses)
    assert model.valid, model.reason
    assert abs(model.azimuth_deg - 40.0) <= AZ_BOUND_DEG
    assert normal_err <= NORMAL_BOUND_DEG


# The realistic cell (docs/reality.md: hand-eye, intrinsics, arm, time stamps, rolling shutter, webcam pipeline,
# the physical mist), the same two cases. Measured by the reality benchmark at 4483aa7 (benchmarks/results/
# reality.json, paper_realistic): mirror +20 seed 0 normal 0.82 deg (azimuth -0.37, stated 1-sigma 0.74), glass -20
# seed 0 normal 0.49 deg (azimuth -0.49, 1-sigma 0.82); over the 18 paper-protocol trials the worst valid normal error
# 1.4 deg. Bound: the target for the realistic RMSE (2 deg), and the stated 1-sigma must cover the error.
REALISTIC_NORMAL_BOUND_DEG = 2.0
REALISTIC_AZ_BOUND_DEG = 1.5


@pytest.mark.parametrize("material,azimuth,seed", CASES)
def test_model_estimator_accuracy_on_a_realistic_cell(material, azimuth, seed):
    result, model, paper, normal_err = _run(material, azimuth, seed, "reality.profile=realistic")
    print(f"\nrealistic {material} az {azimuth:+.0f} seed {seed}: model az error {model.azimuth_deg - azimuth:+.2f} deg, "
          f"normal {normal_err:.2f} deg, 1-sigma {model.uncertainty_deg:.2f} deg, flags {model.flags}")
    assert model.valid, model.reason
    assert "evidence:grain" in model.flags
    assert abs(model.azimuth_deg - azimuth) <= REALISTIC_AZ_BOUND_DEG
    assert normal_err <= REALISTIC_NORMAL_BOUND_DEG
    assert normal_err <= 3.0 * model.uncertainty_deg  # not overconfident
    assert model.details["drying_shrink"] is not None
