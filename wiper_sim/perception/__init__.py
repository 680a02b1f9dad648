"""Perception: images, camera poses and commanded motions in, numbers out.

Pure numpy / scipy / OpenCV: this package never imports mujoco or dm_control and never reads simulator ground
truth. segment: misted-area masks; cross: arm lengths of the cross; normal: the plate normal from a viewpoint scan;
metrics: F-score, IoU, RMSE.
"""

from wiper_sim.perception.cross import CrossMeasurement, backproject, measure_cross
from wiper_sim.perception.metrics import MaskScores, fscore, iou, mask_scores, precision, recall, rmse_deg
from wiper_sim.perception.normal import (Estimate, ModelFitSettings, ScanTimingError, ViewObservation,
                                         check_scan_timing, estimate_model, estimate_paper, tilt_from_length,
                                         viewpoint_angles)
from wiper_sim.perception.segment import (METHODS, SegmentContext, expected_cross_rect, plane_homography,
                                          register_reference, segment, segment_diff_grabcut, segment_difference,
                                          segment_grabcut)

__all__ = [
    "CrossMeasurement", "backproject", "measure_cross",
    "MaskScores", "fscore", "iou", "mask_scores", "precision", "recall", "rmse_deg",
    "Estimate", "ModelFitSettings", "ScanTimingError", "ViewObservation", "check_scan_timing", "estimate_model",
    "estimate_paper", "tilt_from_length", "viewpoint_angles",
    "METHODS", "SegmentContext", "expected_cross_rect", "plane_homography", "register_reference", "segment",
    "segment_diff_grabcut", "segment_difference", "segment_grabcut",
]
