"""Which normal a trial wipes along when the model's estimate is not within its claim (trial/run._wipe_normal)."""

from types import SimpleNamespace

import numpy as np
import pytest

from wiper_sim.perception.normal import Estimate, normal_from_angles
from wiper_sim.trial.active_vapor import TrialRefused
from wiper_sim.trial.run import _wipe_normal


def _estimate(az_deg: float, method: str, valid: bool, unc_deg: float, rejection: str = "") -> Estimate:
    az = np.deg2rad(az_deg)
    return Estimate(az, 0.0, normal_from_angles(az, 0.0), unc_deg, 20, method, valid,
                    "" if valid else f"rejected: {rejection}", rejection=rejection)


def _vapor(model: Estimate, paper: Estimate) -> SimpleNamespace:
    return SimpleNamespace(estimate_model=model, estimate_paper=paper)


PAPER = _estimate(-5.0, "paper", True, 2.5)


def test_a_valid_model_estimate_is_wiped_along():
    chosen = _wipe_normal(_vapor(_estimate(-20.0, "model", True, 0.4), PAPER), 6.0)
    assert np.allclose(chosen.normal_stage, normal_from_angles(np.deg2rad(-20.0), 0.0))
    assert (chosen.choice, chosen.source) == ("model", "estimate (model)")
    assert not chosen.felt_for_first


def test_a_model_fit_only_too_uncertain_beats_the_paper_within_the_bound():
    model = _estimate(-19.0, "model", False, 2.8, "uncertain")
    chosen = _wipe_normal(_vapor(model, PAPER), 6.0)
    assert np.allclose(chosen.normal_stage, model.normal)
    assert chosen.choice == "model_beyond_claim" and not chosen.felt_for_first
    assert "beyond its claim" in chosen.source and "2.8" in chosen.source


def test_the_paper_takes_over_past_the_bound_or_for_another_fault():
    for model in (_estimate(-19.0, "model", False, 8.7, "uncertain"),
                  _estimate(-43.0, "model", False, 3.5, "out_of_range")):
        chosen = _wipe_normal(_vapor(model, PAPER), 6.0)
        assert np.allclose(chosen.normal_stage, PAPER.normal)
        assert chosen.choice == "paper" and chosen.felt_for_first  # the paper's answer is touched for first
        assert chosen.source.startswith("estimate (paper; model: rejected")
    # 0 keeps only valid estimates
    assert _wipe_normal(_vapor(_estimate(-19.0, "model", False, 2.8, "uncertain"), PAPER), 0.0).choice == "paper"


def test_a_wipe_normal_with_an_unknown_choice_is_refused():
    from wiper_sim.trial.run import WipeNormal

    with pytest.raises(ValueError, match="WipeNormal.choice = 'guess': one of model, model_beyond_claim"):
        WipeNormal(PAPER.normal, "guess", "a guess")


def test_no_usable_estimate_refuses_the_trial():
    model = _estimate(-19.0, "model", False, 9.0, "uncertain")
    paper = _estimate(float("nan"), "paper", False, float("nan"), "no_fit")
    with pytest.raises(TrialRefused, match="no valid normal estimate"):
        _wipe_normal(_vapor(model, paper), 6.0)


def test_the_summary_line_says_when_the_trial_wiped_beyond_the_claim():
    from wiper_sim.cli.common import trial_summary

    record = {"status": "ok", "azimuth_est_deg": -6.1, "elevation_est_deg": 0.0, "estimator": "paper",
              "normal_error_deg": 6.1, "wipe_normal_error_deg": 3.03, "wipe_normal_choice": "model_beyond_claim",
              "wipe_normal_source": "estimate (model beyond its claim: 2.2 deg 1-sigma <= ...)"}
    assert "wiped along the model's fit beyond its claim, 3.03° off" in trial_summary(record)
    record["wipe_normal_choice"], record["wipe_normal_source"] = "model", "estimate (model)"
    assert "beyond its claim" not in trial_summary(record)
