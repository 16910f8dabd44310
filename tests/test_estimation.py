import math

import numpy as np
import pytest

from companion.estimation.box_tracker import BoxTrack, MultiBoxTracker
from companion.estimation.ranging import choose_height, similar_triangles_distance
from companion.estimation.target import PadMeasurement, TargetEstimator
from companion.estimation.vehicle_state import StateHistory
from sitl.ranging_study import ranging_table


def meas(t, n, e, d=0.0, sigma=0.05, heading=0.3):
    return PadMeasurement(t, np.array([n, e, d]), heading, 10.0, sigma)


def test_static_pad_estimate_converges_and_its_sigma_shrinks():
    rng = np.random.default_rng(1)
    est = TargetEstimator()
    for k in range(90):
        est.add(meas(k / 30, 5 + rng.normal(0, 0.05), -2 + rng.normal(0, 0.05)))
    e = est.estimate(3.0)
    assert np.allclose(e.position_ned[:2], [5, -2], atol=0.03)
    assert np.linalg.norm(e.velocity_ne) < 0.1
    assert e.horizontal_sigma_m < 0.03


def test_moving_pad_velocity_is_estimated_and_the_estimate_is_predicted_to_now():
    rng = np.random.default_rng(2)
    est = TargetEstimator(acceleration_sigma_m_s2=0.3, moving=True)
    for k in range(150):
        t = k / 30
        est.add(meas(t, 1.0 + rng.normal(0, 0.03), 0.5 * t + rng.normal(0, 0.03)))
    e = est.estimate(5.0 + 0.5)  # half a second after the last frame
    assert e.velocity_ne == pytest.approx([0.0, 0.5], abs=0.06)
    assert e.position_ned[1] == pytest.approx(0.5 * 5.5, abs=0.08)


@pytest.mark.parametrize("moving", [False, True])
def test_a_glitch_close_up_moves_a_fixed_pad_once_but_becomes_a_drift_of_a_moving_one(moving):
    """The windy pattern landing's old miss: six measurements 12 cm off, then the pad out of view
    while the vehicle descends blind for 2.3 s. A moving pad's estimator takes the jump for a
    velocity and carries it along; a fixed pad's has no velocity to carry."""
    rng = np.random.default_rng(5)
    est = TargetEstimator(acceleration_sigma_m_s2=0.15, moving=moving)
    for k in range(300):  # 10 s of a still pad
        est.add(meas(k / 30, 3.0 + rng.normal(0, 0.01), 1.0 + rng.normal(0, 0.01), sigma=0.02))
    for k in range(6):
        est.add(meas(10.0 + k / 30, 3.0, 1.12, sigma=0.03))
    after_glitch = est.estimate(10.0 + 5 / 30).position_ned[1]
    e = est.estimate(12.5)
    if moving:
        assert e.velocity_ne[1] > 0.03 and e.position_ned[1] > after_glitch + 0.1
    else:
        assert np.all(e.velocity_ne == 0.0)
        assert e.position_ned[1] == pytest.approx(after_glitch)
        assert after_glitch < 1.08


def test_outliers_are_gated_and_a_persistent_jump_restarts_the_estimate():
    est = TargetEstimator()
    for k in range(30):
        est.add(meas(k / 30, 0.0, 0.0, sigma=0.02))
    assert est.add(meas(1.0, 3.0, 0.0, sigma=0.02)) is False
    assert est.estimate().position_ned[0] == pytest.approx(0.0, abs=0.01)
    for k in range(4):
        est.add(meas(1.1 + k / 30, 3.0, 0.0, sigma=0.02))
    assert est.estimate().position_ned[0] == pytest.approx(3.0, abs=0.05)


def test_state_history_interpolates_across_the_yaw_wrap():
    h = StateHistory()
    h.add_attitude(0.0, 0.0, 0.0, math.radians(179))
    h.add_attitude(0.1, 0.0, 0.0, math.radians(-179))
    h.add_position(0.0, [0, 0, -10])
    h.add_position(0.1, [1, 0, -10])
    pose = h.pose_at(0.05)
    assert abs(abs(math.degrees(pose.yaw)) - 180) < 1e-6
    assert pose.position_ned[0] == pytest.approx(0.5)


def test_box_track_smooths_bridges_and_gates():
    rng = np.random.default_rng(3)
    tr = BoxTrack((100, 100, 140, 130), 0.0)
    for k in range(1, 30):
        t = k / 30
        cx = 120 + 60 * t  # moving right at 60 px/s
        tr.predict(t)
        tr.update((cx - 20 + rng.normal(0, 1), 100 + rng.normal(0, 1), cx + 20 + rng.normal(0, 1), 130 + rng.normal(0, 1)))
    assert tr.velocity_px_s[0] == pytest.approx(60, abs=10)
    # A dropout of 5 frames is bridged by prediction.
    tr.predict(34 / 30)
    x1, _, x2, _ = tr.box
    assert (x1 + x2) / 2 == pytest.approx(120 + 60 * 34 / 30, abs=4)
    # A box far from the prediction is rejected.
    assert tr.update((500, 400, 540, 430)) is False


def test_multi_tracker_keeps_identities_through_crossing_paths():
    trk = MultiBoxTracker()
    ids = None
    for k in range(40):
        t = k / 30
        a = (100 + 100 * t, 100, 130 + 100 * t, 130)
        b = (300 - 100 * t, 200, 330 - 100 * t, 230)
        confirmed = trk.step(t, [a, b], ["person", "person"])
        if k == 5:
            ids = {round(c.box[1]): c.id for c in confirmed}
    final = {round(c.box[1]): c.id for c in trk.confirmed()}
    assert ids and final == ids


def test_height_choice_prefers_an_agreeing_rangefinder_and_rejects_a_disagreeing_one():
    assert similar_triangles_distance(900.0, 1.2, 54.0) == pytest.approx(20.0)
    c = choose_height(5.0, 5.1, 4, 5.05, math.radians(3))
    assert c.source == "rangefinder" and c.height_m == pytest.approx(5.05 * math.cos(math.radians(3)))
    c = choose_height(5.0, 5.1, 4, 3.0, math.radians(3))  # sees something on the pad
    assert c.source == "pnp"
    c = choose_height(5.0, 5.1, 1, None, 0.0)
    assert c.source == "similar_triangles" or c.source == "pnp"
    assert choose_height(5.0, 5.1, 4, 5.0, math.radians(25)).source == "pnp"  # too tilted


@pytest.mark.sim  # renders the pad from 2 to 30 m
def test_similar_triangles_height_within_5_percent_from_2_to_30_m(demo_mission):
    rows = ranging_table(demo_mission, seed=1)
    for r in rows:
        assert r.similar_triangles_m is not None, r
        assert abs(r.error_pct(r.similar_triangles_m)) < 5.0, r
        assert abs(r.error_pct(r.pnp_m)) < 5.0, r


def test_the_detector_is_told_the_cameras_height_by_the_rangefinder_only():
    """The pattern detector needs the camera's height to know part of the outer ring from the
    whole of it (tests/test_pattern_positioning.py); the pipeline gives it the rangefinder's when
    fresh and the vehicle level enough, and never the estimate's (from the same detector: in the
    windy sim a first range 30 % short then rejected every right box after it, and the pad was lost)."""
    from companion.config import CameraMount
    from companion.pipeline import PerceptionPipeline

    class HeightRecorder:
        heights = []

        def detect(self, image, timestamp, gravity_cam=None, height_m=None):
            self.heights.append(height_m)
            return None

    history = StateHistory()
    for t in (0.0, 2.0):
        history.add_position(t, (1.0, 2.0, -4.0))
        history.add_attitude(t, 0.0, 0.0, 0.3)
    reading = [(1.0, 5.1)]
    detector = HeightRecorder()
    pipe = PerceptionPipeline(None, detector, history, CameraMount(offset_frd_m=(0.0, 0.0, 0.1)), rangefinder=lambda: reading[0])
    image = np.zeros((48, 64, 3), np.uint8)
    pipe.process(image, 1.0)  # fresh rangefinder, camera 0.1 m below it
    reading[0] = (0.0, 5.1)
    pipe.process(image, 1.0)  # stale rangefinder, no estimate yet
    pipe.estimator.add(PadMeasurement(1.0, np.array([1.0, 2.0, 0.0]), None, 4.0, 0.05))
    pipe.process(image, 1.0)  # an estimate, but no rangefinder
    history.add_position(3.0, (1.0, 2.0, -4.0))
    history.add_attitude(3.0, 0.35, 0.0, 0.3)
    reading[0] = (3.0, 5.1)
    pipe.process(image, 3.0)  # fresh, but rolled 20 deg
    assert detector.heights[0] == pytest.approx(5.0)
    assert detector.heights[1:] == [None, None, None]


def test_a_fixed_pad_in_a_drifting_frame_is_carried_on_out_of_view():
    """The landing's frame moves over the ground at the autopilot's velocity error (PX4 SIH:
    0.1-0.3 m/s for seconds), so a fixed pad drifts in it. Tracked as the frame's drift, the pad
    is where the estimate says 0.4 s after it left the view (the final descent); a still-frame
    model leaves it behind by the drift."""
    def run(frame_sigma):
        rng = np.random.default_rng(1)
        est = TargetEstimator(frame_velocity_sigma_m_s=frame_sigma)
        for k in range(90):
            t = k / 30
            est.add(meas(t, 2 + 0.25 * t + rng.normal(0, 0.01), -1 - 0.15 * t + rng.normal(0, 0.01), sigma=0.015))
        t = 89 / 30 + 0.4
        return est.estimate(t), np.array([2 + 0.25 * t, -1 - 0.15 * t])

    e, truth = run((0.2, 0.19))
    assert np.linalg.norm(e.position_ned[:2] - truth) < 0.03
    assert e.velocity_ne == pytest.approx([0.25, -0.15], abs=0.05)
    still, truth = run((0.0, 0.0))
    assert np.linalg.norm(still.position_ned[:2] - truth) > 0.1


def test_the_rangefinder_gives_the_pads_level_out_of_view_and_a_reading_off_the_pad_is_refused():
    est = TargetEstimator(frame_velocity_sigma_m_s=(0.2, 0.19))
    for k in range(30):
        est.add(meas(k / 30, 1.0, 1.0, d=0.0, sigma=0.02))
    # The vehicle sank unseen: the rangefinder puts the pad 8 cm higher in the frame than the
    # estimate (the vertical velocity error moved the frame).
    for k in range(10):
        assert est.add_height(1.0 + k / 30, -0.08, 0.03)
    assert est.estimate(1.3).position_ned[2] == pytest.approx(-0.08, abs=0.02)
    # Something under the rangefinder (a box on the pad, 0.4 m tall) is not the pad's level.
    assert est.add_height(1.4, -0.48, 0.03) is False


def test_the_autopilots_velocity_error_is_measured_against_its_position_and_starts_again_after_a_silence():
    from companion.estimation.vehicle_state import AutopilotVelocityError

    rng = np.random.default_rng(2)
    witness = AutopilotVelocityError(window_s=0.5)
    assert np.all(np.isnan(witness.update(0.0, [0, 0, 0], [0.5, 0.0, 0.0])))
    for k in range(1, 30):
        # It says 0.5 m/s north and nothing east; its position moves 0.3 m/s north, 0.1 m/s west.
        e = witness.update(k / 30, [0.3 * k / 30 + rng.normal(0, 0.005), -0.1 * k / 30, 0.0], [0.5, 0.0, 0.0])
    assert e == pytest.approx([0.2, 0.1, 0.0], abs=0.03)
    assert np.all(np.isnan(witness.update(5.0, [9.0, 9.0, 0.0], [0.0, 0.0, 0.0])))  # 4 s of silence
