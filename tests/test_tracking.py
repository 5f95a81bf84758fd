"""The tracking fast path (rig.vision.tracking): a smooth stream is located from the predicted
pose and agrees with the full pipeline; a jump in the trajectory, a prediction that puts the
luminaires' IDs in the wrong places, and luminaires leaving the view all end in the full
pipeline's answer or the same one, never in a wrong pose."""

from __future__ import annotations

import numpy as np
import pytest

from rig.model.pose import Pose
from rig.sim.trajectory import thesis_loop
from rig.track.sources import SimTrajectory, binned_mode
from rig.vision.frames import FrameView
from rig.vision.locator import Locator
from rig.vision.tracking import Prior, StreamLocator, locate_predicted

FPS = 30.0


@pytest.fixture(scope="module")
def stream(room, camera):
    """Seven binned frames 0.3 s into the thesis loop at 0.5 m/s, as LED13 leaves the view,
    and one frame 2.5 s further on (a place 1.25 m away)."""
    binned = binned_mode(camera, 2)
    path = thesis_loop(0.5)
    frames = SimTrajectory(room, binned, _shifted(path, 0.3), fps=FPS, duration_s=7 / FPS, seed=11).frames_rendered
    far = SimTrajectory(room, binned, _shifted(path, 2.8), fps=FPS, duration_s=1 / FPS, seed=12).frames_rendered
    return binned, frames, far[0]


def _shifted(path, start_s):
    class Later:
        def pose_at(self, t):
            return path.pose_at(start_s + t)
    return Later()


def _error_m(result, truth) -> float:
    return float(np.linalg.norm(np.subtract(result.position_m, truth["position_m"])))


def test_a_smooth_stream_takes_the_fast_path_and_agrees_with_the_full_pipeline(room, stream):
    binned, frames, _ = stream
    tracked, full = StreamLocator(Locator(room, binned)), Locator(room, binned)
    for n, (bayer, pattern, black, truth) in enumerate(frames):
        result = tracked.locate_bayer(bayer, pattern, black, timestamp_s=n / FPS)
        reference = full.locate_bayer(bayer, pattern, black)
        assert result.ok and reference.ok
        assert result.tracked == (n > 0)            # the first frame has nothing to predict from
        assert _error_m(result, truth) < 0.003
        assert np.linalg.norm(np.subtract(result.position_m, reference.position_m)) < 0.002
        # the same luminaires, LED13 leaving the view included (named in neither pose)
        assert sorted(led.id for led in result.leds) == sorted(led.id for led in reference.leds)
        assert result.covariance is not None and result.covariance.shape == (6, 6)
    assert tracked.counts == {"fast": len(frames) - 1, "full": 1}


def test_a_jump_in_the_trajectory_falls_back_to_the_full_pipeline(room, stream):
    binned, frames, (bayer, pattern, black, truth) = stream
    tracked = StreamLocator(Locator(room, binned))
    for n, (b, p, bl, _) in enumerate(frames[:3]):
        tracked.locate_bayer(b, p, bl, timestamp_s=n / FPS)
    # the next frame in time shows a place 1.25 m away: the prediction cannot vouch for it
    result = tracked.locate_bayer(bayer, pattern, black, timestamp_s=3 / FPS)
    assert not result.tracked and sum(tracked.fallbacks.values()) == 1
    assert result.ok and _error_m(result, truth) < 0.005
    # and the track goes on from there (the prediction is the new place, standing still)
    again = tracked.locate_bayer(bayer, pattern, black, timestamp_s=4 / FPS)
    assert again.tracked and _error_m(again, truth) < 0.005


def test_a_prediction_that_puts_the_ids_in_the_wrong_places_is_refused(room, stream):
    """A predicted pose one luminaire spacing off: every region holds a neighbour, or nothing:
    the fast path names the disagreement instead of a pose."""
    binned, frames, _ = stream
    locator = Locator(room, binned)
    bayer, pattern, black, _ = frames[0]
    right = locator.locate_bayer(bayer, pattern, black)
    pose = Pose(np.asarray(right.rotation), np.asarray(right.position_m))   # thesis room: right-handed
    a, b = (np.asarray(locator.geometry.leds[i].position) for i in (0, 1))
    wrong = Pose(pose.rotation, pose.position + np.array([*(a - b)[:2], 0.0]))
    view = FrameView(bayer, pattern=pattern, black_level=black)
    answer = locate_predicted(locator, view, Prior(wrong, 1.0, right.background_level))
    assert isinstance(answer, str) and "predicted" in answer and "decoded" in answer, answer
    # a stream that knows every luminaire reads only a few IDs a frame, in turn: whichever
    # turn it is, the luminaires it reads name the shift
    known = {i: (led.frequency_hz, 1.0) for i, led in enumerate(locator.room.leds)}
    for turn in range(len(known)):
        answer = locate_predicted(locator, view, Prior(wrong, 1.0, right.background_level, known=known, turn=turn))
        assert isinstance(answer, str) and "decoded" in answer, (turn, answer)
    # the same pose a millimetre off is a fix, the full pipeline's
    near = locate_predicted(locator, view, Prior(Pose(pose.rotation, pose.position + 0.001), 1.0,
                                                 right.background_level))
    assert not isinstance(near, str) and near.ok and near.tracked
    assert np.linalg.norm(np.subtract(near.position_m, right.position_m)) < 0.002


def test_a_stream_that_loses_its_frames_starts_again_from_the_full_pipeline(room, stream):
    binned, frames, _ = stream
    tracked = StreamLocator(Locator(room, binned), max_gap_s=0.5)
    bayer, pattern, black, truth = frames[0]
    tracked.locate_bayer(bayer, pattern, black, timestamp_s=0.0)
    dark = np.full_like(bayer, black)                 # a covered lens: no fix, the track goes stale
    assert not tracked.locate_bayer(dark, pattern, black, timestamp_s=1 / FPS).ok
    late = tracked.locate_bayer(bayer, pattern, black, timestamp_s=2.0)     # 2 s later
    assert late.ok and not late.tracked and _error_m(late, truth) < 0.003


def test_the_prediction_carries_the_last_motion_on_and_holds_still_after_a_jump(room, camera):
    """Constant velocity and turn rate from the last two fixes; a turn or a move too fast for
    one frame (a jump) is not carried on."""
    stream = StreamLocator(Locator(room, binned_mode(camera, 2)))
    stream._background = 2.0
    stream._history = [(0.0, Pose.upward([1.0, 1.0, 0.25], 10.0)), (0.1, Pose.upward([1.02, 1.0, 0.25], 11.0))]
    prior = stream._prior(0.2)
    expected = Pose.upward([1.04, 1.0, 0.25], 12.0)
    assert prior.moving and np.allclose(prior.pose.position, expected.position)
    assert prior.pose.angle_to(expected) < 1e-6
    stream._history[1] = (0.1, Pose.upward([1.02, 1.0, 0.25], 100.0))      # 90 degrees in a frame
    prior = stream._prior(0.2)
    assert not prior.moving and prior.pose.angle_to(Pose.upward([1.02, 1.0, 0.25], 100.0)) < 1e-9
    assert stream._prior(0.7) is None                                         # 0.6 s without a fix


def test_the_fast_path_reads_every_luminaires_id_within_a_few_frames(room, stream):
    """Reading two IDs a frame in turn: each luminaire in view is read at least every
    ceil(n / 2) frames, one new to the stream at once, and all of them after a jump."""
    from rig.vision.tracking import ID_READS, _ids_to_read

    class Seen:
        def __init__(self, index):
            self.index = index

    predicted = [Seen(i) for i in (0, 2, 3, 5, 6, 7)]
    known = {i: (1000.0, 1.0) for i in (0, 2, 3, 5, 6, 7)}
    pose = Pose.upward([1.0, 1.0, 0.3])
    reads = [_ids_to_read(predicted, Prior(pose, 1.0, 0.0, known=known, turn=t)) for t in range(6)]
    assert all(len(r) == ID_READS for r in reads)
    every = -(-len(predicted) // ID_READS)
    for start in range(len(reads) - every + 1):
        assert set().union(*reads[start:start + every]) == set(known)
    newcomer = _ids_to_read(predicted + [Seen(1)], Prior(pose, 1.0, 0.0, known=known, turn=0))
    assert 1 in newcomer
    assert _ids_to_read(predicted, Prior(pose, 1.0, 0.0, moving=False, known=known)) == set(known)


def test_the_fast_path_reads_ids_within_the_row_times_sigma_as_the_full_pipeline_does(room):
    """A luminaire 5 % off its table frequency: beyond the 1 % drift and its own reading, within the
    tolerance that a frame's row time known to ±3 % gives (the full pipeline's scale_sigma)."""
    from test_vision import _profile
    from rig.vision.decode import FrequencyDecoder
    from rig.vision.tracking import _decode_expecting
    decoder = FrequencyDecoder(room)
    led = room.leds.index(room.by_id("LED12"))                # 3.5 kHz
    profile = _profile(1.05 * room.leds[led].frequency_hz)
    assert _decode_expecting(decoder, profile, 1.0, 0.0, led).best == -1
    assert _decode_expecting(decoder, profile, 1.0, 0.03, led).best == led
    full = decoder.decode(profile, 1.0, decoder.estimate(profile), 0.03)
    assert full.best == led                                   # the full pipeline's reading agrees


def test_a_fast_path_frame_keeps_the_row_time_and_its_sigma_its_full_locate_fitted(room, stream):
    binned, frames, _ = stream
    tracked = StreamLocator(Locator(room, binned))
    results = [tracked.locate_bayer(b, p, bl, timestamp_s=n / FPS) for n, (b, p, bl, _) in enumerate(frames[:3])]
    assert all(r.ok for r in results) and [r.tracked for r in results] == [False, True, True]
    assert results[0].row_time_sigma > 0                    # fitted over the frame's luminaires
    assert all(r.row_time_sigma == results[0].row_time_sigma and r.row_time_us == results[0].row_time_us
               for r in results[1:])
