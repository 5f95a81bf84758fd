"""Uncertainty of a fix: the covariance the locator reports is the spread its poses really have
when the centres are noisy, it is in the JSON, the true pose lies inside it, and a configured
limit refuses a fix less certain than that."""

from __future__ import annotations

import numpy as np
import pytest

from rig.config import defaults
from rig.model.pose import Pose
from rig.sim import Simulator
from rig.vision.locator import Locator
from rig.vision.locator_choice import locator_for_config
from rig.vision.pnp import reprojection, solve_pose
from rig.vision.uncertainty import (POSTERIOR_PRIOR_DOF, pose_covariance, pose_error,
                                    position_sigma_m, shared_sigmas)


def test_covariance_matches_the_spread_of_poses_from_noisy_centres(room, camera, rng):
    truth = Pose.upward([1.9, 1.2, 0.3], 35.0, tilt_x_deg=4.0)
    leds = np.array([room.by_id(i).position for i in ("LED3", "LED4", "LED7", "LED8", "LED12")])
    ideal = reprojection(truth, leds, camera.matrix)
    sigma = 0.4
    errors = []
    for _ in range(300):
        noisy = ideal + rng.normal(0, sigma, ideal.shape)
        sol = solve_pose(leds, noisy, camera.matrix, max_residual_px=10 * sigma)
        assert sol.ok
        errors.append(pose_error(sol.pose, truth))
    spread = np.cov(np.array(errors).T)
    predicted = pose_covariance(leds, truth, camera.matrix, [sigma] * len(leds))
    assert np.sqrt(np.diag(spread)) == pytest.approx(np.sqrt(np.diag(predicted)), rel=0.2)
    nees = np.mean([e @ np.linalg.solve(predicted, e) for e in errors]) / 6
    assert nees == pytest.approx(1.0, abs=0.25)


@pytest.fixture(scope="module")
def frame(room, half_camera):
    pose = Pose.upward([1.75, 1.15, 0.256], 70.0)
    return pose, Simulator(room, half_camera).render(pose, seed=5)


def test_a_fix_carries_its_covariance_in_the_json(room, half_camera, frame):
    truth, rendered = frame
    result = Locator(room, half_camera).locate_bayer(rendered.bayer, rendered.sensor.pattern, rendered.sensor.black_level)
    assert result.ok, result.reason
    cov = result.covariance
    assert cov.shape == (6, 6) and np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    doc = result.to_json("frame.tiff")
    assert np.array(doc["covariance"]) == pytest.approx(cov, rel=1e-3)
    assert doc["position_sigma_m"] == pytest.approx(position_sigma_m(cov), rel=1e-3)
    assert 1e-5 < doc["position_sigma_m"] < 0.01
    err = pose_error(result.pose, truth)
    assert err @ np.linalg.solve(cov, err) < 6 * 9        # within about 3 sigma per degree of freedom


def test_a_fix_less_certain_than_the_limit_is_refused(room, half_camera, frame):
    _, rendered = frame
    cfg = defaults().with_overrides({"positioning": {"max_position_sigma_m": 1e-6}})
    locator = locator_for_config(cfg, room, half_camera)
    result = locator.locate_bayer(rendered.bayer, rendered.sensor.pattern, rendered.sensor.black_level)
    assert not result.ok
    assert "exceeds the limit 1e-06 m ([positioning] max_position_sigma_m)" in result.reason


def test_calibration_and_survey_errors_widen_the_covariance_as_much_as_they_move_the_pose(room, camera, rng):
    truth = Pose.upward([1.7, 1.1, 0.3], 20.0)
    leds = np.array([room.by_id(i).position for i in ("LED3", "LED4", "LED7", "LED8", "LED11", "LED12")])
    ideal = reprojection(truth, leds, camera.matrix)
    errors = []
    for _ in range(300):                    # the camera file's principal point and the survey off
        k = camera.matrix.copy()
        k[:2, 2] += rng.normal(0, 1.5, 2)
        surveyed = leds + rng.normal(0, 0.003, leds.shape)
        sol = solve_pose(surveyed, ideal, k, max_residual_px=20.0)
        assert sol.ok
        errors.append(pose_error(sol.pose, truth))
    spread = np.sqrt(np.diag(np.cov(np.array(errors).T)))
    predicted = pose_covariance(leds, truth, camera.matrix, [1e-3] * len(leds), survey_sigma_m=0.003,
                                intrinsics_sigma_px=(0.0, 0.0, 1.5, 1.5))
    assert spread == pytest.approx(np.sqrt(np.diag(predicted)), rel=0.25)


@pytest.mark.slow
def test_a_ring_luminaires_position_sigma_covers_its_error():
    """The ring/hotspot downlight's outline is not a circle: its centre's systematic error does
    not average down over the outline, and the covariance says so (it used to claim 4-5x less)."""
    from rig.sim.scenarios import build

    scenario = build("thesis-ring", quick=True)
    locator = Locator(scenario.locator_room, scenario.locator_camera, max_tilt_deg=scenario.mount_tilt_deg)
    nees = []
    for index in range(2):
        frame = scenario.render(index)
        result = locator.locate_bayer(frame.bayer, frame.sensor.pattern, frame.sensor.black_level)
        assert result.ok, result.reason
        err = pose_error(result.pose, frame.pose)[:3]
        nees.append(err @ np.linalg.solve(result.covariance[:3, :3], err) / 3)
        assert np.linalg.norm(err) < 3 * position_sigma_m(result.covariance)
    assert np.mean(nees) < 4.0


def test_residuals_larger_than_the_centres_noise_widen_the_covariance(room, camera, rng):
    truth = Pose.upward([1.9, 1.2, 0.3], 35.0)
    leds = np.array([room.by_id(i).position for i in ("LED3", "LED4", "LED7", "LED8", "LED12")])
    told = pose_covariance(leds, truth, camera.matrix, [0.1] * len(leds))
    fitting = np.full(len(leds), 0.1 * np.sqrt(4 / 5))      # chi-square = dof: what the noise explains
    assert pose_covariance(leds, truth, camera.matrix, [0.1] * len(leds), residuals_px=fitting) == \
        pytest.approx(told, rel=1e-6)
    off = np.full(len(leds), 1.0)                 # ten times what the centres claim
    widened = pose_covariance(leds, truth, camera.matrix, [0.1] * len(leds), residuals_px=off)
    # the posterior scale of the variances: (prior dof + chi-square) / (prior dof + dof)
    scale = (POSTERIOR_PRIOR_DOF + 5 * 100) / (POSTERIOR_PRIOR_DOF + 4)
    assert position_sigma_m(widened) == pytest.approx(position_sigma_m(told) * np.sqrt(scale), rel=1e-3)


def test_errors_shared_by_every_centre_are_in_the_covariance(room, camera, rng):
    """Many luminaires average their own noise down, not a shift and a scale that all their
    centres share: with those in the model, the normalised error of poses from such centres is
    about 1; without, the covariance claims several times too much."""
    truth = Pose.upward([1.9, 1.2, 0.3], 35.0)
    leds = np.array([led.position for led in room.leds])
    ideal = reprojection(truth, leds, camera.matrix)
    sigma = 0.03
    shift_px, fx_px, fy_px = shared_sigmas(leds, truth, camera.matrix, [sigma ** 2] * len(leds))[[2, 0, 1]]
    principal = camera.matrix[:2, 2]
    errors = []
    for _ in range(300):
        scale = rng.normal(0, [fx_px / camera.matrix[0, 0], fy_px / camera.matrix[1, 1]])
        centres = ideal + rng.normal(0, shift_px, 2) + (ideal - principal) * scale + rng.normal(0, sigma, ideal.shape)
        sol = solve_pose(leds, centres, camera.matrix, max_residual_px=1.0)
        assert sol.ok
        errors.append(pose_error(sol.pose, truth))
    nees = lambda cov: np.mean([e @ np.linalg.solve(cov, e) for e in errors]) / 6
    assert nees(pose_covariance(leds, truth, camera.matrix, [sigma] * len(leds), shared_errors=True)) == \
        pytest.approx(1.0, abs=0.3)
    assert nees(pose_covariance(leds, truth, camera.matrix, [sigma] * len(leds))) > 2.0
