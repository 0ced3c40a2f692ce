"""The tracker's state machine with fakes (tests/fakes.py): the keyframe taken, a frame lost, relocalized, a new
segment, a return to an earlier keyframe, a session that starts in a saved map, a plugin that raises."""

from __future__ import annotations

import numpy as np
import pytest
from fakes import FakeIndex, FakeRegistrar, OverlapPolicy, frame, keyframe, mapping, moving, pipeline

from slamkit.core.errors import PluginError
from slamkit.frontend.keyframe import KeyframeIds
from slamkit.frontend.tracker import Tracker


def _tracker(truth, sees=lambda a, b: True, index=None, **kw):
    settings = {k: kw.pop(k) for k in list(kw) if k in ("new_segment_after",)}
    return Tracker(FakeRegistrar(truth, sees), OverlapPolicy(), pipeline(**settings), mapping(), index, **kw)


def test_the_first_frame_is_keyframe_zero_at_the_origin():
    r = _tracker(moving(3)).process(frame(0))
    assert r.tracked and np.array_equal(r.T_world_cam, np.eye(4))
    assert r.new_keyframe is not None and r.new_keyframe.kf_id == 0 and r.record.method == "first_frame"


def test_frames_chain_onto_the_keyframe_and_a_new_one_is_taken_when_the_overlap_falls():
    truth = moving(8)
    t = _tracker(truth)
    results = [t.process(frame(i)) for i in range(8)]
    new = [r.frame.index for r in results if r.new_keyframe is not None]
    assert new == [0, 4]  # overlap 1 - 0.1 * 4 = 0.6 < 0.65 at four frames from the keyframe
    assert results[4].new_keyframe.ref_id == 0 and results[5].kf_id == 1
    for i, r in enumerate(results):  # poses are the true ones (relative to frame 0, which is the origin)
        assert np.allclose(r.T_world_cam, truth[i])


def test_a_frame_that_does_not_register_is_lost_and_keeps_no_pose():
    t = _tracker(moving(5), sees=lambda a, b: a != 2)
    results = [t.process(frame(i)) for i in range(4)]
    assert results[2].T_world_cam is None and results[2].record.status == "lost"
    assert "RANSAC found 2 inliers" in results[2].record.reason
    assert results[3].tracked and np.allclose(results[3].T_world_cam, moving(5)[3])  # against the keyframe again


def test_a_frame_without_depth_is_lost():
    t = _tracker(moving(3))
    t.process(frame(0))
    r = t.process(frame(1, depth=False))
    assert not r.tracked and r.record.reason == "no valid depth"


def test_a_lost_frame_is_relocalized_against_a_keyframe_that_looks_alike():
    truth = moving(12)
    index = FakeIndex()
    # frames 5..6 cannot register to keyframe 1 (frame 4); frame 7 sees keyframe 0 (frame 0) again
    t = _tracker(truth, sees=lambda a, b: not (5 <= a <= 7 and b == 4), index=index)
    for i in range(5):
        r = t.process(frame(i))
        if r.new_keyframe is not None:
            index.keyframes.append(r.new_keyframe)
    index.alike = [(0, 0.9)]
    lost = t.process(frame(5))
    assert lost.tracked and lost.record.relocalized_to == 0 and np.allclose(lost.T_world_cam, truth[5])
    assert 0 in index.touched


def test_relocalization_needs_the_loop_closure_evidence():
    truth = moving(8)
    index = FakeIndex()
    t = _tracker(truth, sees=lambda a, b: a < 5, index=index)
    for i in range(5):
        r = t.process(frame(i))
        if r.new_keyframe is not None:
            index.keyframes.append(r.new_keyframe)
    index.alike = [(0, 0.1)]  # below mapping.loop_min_similarity: not even tried
    r = t.process(frame(5))
    assert not r.tracked and r.record.relocalization == "no earlier keyframe confirmed (tried none)"


def test_tracking_that_stays_lost_begins_a_new_segment():
    truth = moving(10)
    t = _tracker(truth, sees=lambda a, b: a < 3 or (a >= 6 and b >= 6), new_segment_after=3)
    results = [t.process(frame(i)) for i in range(8)]
    assert [r.tracked for r in results[3:6]] == [False, False, False]
    seg = results[6]
    assert seg.tracked and seg.record.method == "new_segment" and seg.new_keyframe.segment == 1
    assert seg.new_keyframe.information is None  # placed where tracking was lost: no measurement
    assert results[7].tracked and results[7].kf_id == seg.new_keyframe.kf_id


def test_a_return_to_an_earlier_keyframe_is_a_revisit_not_a_new_keyframe():
    # out and back: frames 0..4 go along x, 5..8 come back
    xs = [0, 1, 2, 3, 4, 3, 2, 1, 0]
    truth = {i: np.eye(4) for i in range(9)}
    for i, x in enumerate(xs):
        truth[i][0, 3] = 0.02 * x
    index = FakeIndex()
    t = _tracker(truth, index=index)
    t.registrar.register = _overlap_by_distance(t.registrar, truth)
    results = []
    for i in range(9):
        r = t.process(frame(i))
        results.append(r)
        if r.new_keyframe is not None:
            index.keyframes.append(r.new_keyframe)
    revisits = [r for r in results if r.revisit is not None]
    assert revisits and revisits[-1].revisit.b == 0 and results[-1].kf_id == 0
    assert len(index.keyframes) == 2  # the way back made no keyframe


def _overlap_by_distance(reg, truth):
    """Overlap by distance in x (a camera coming back overlaps its first keyframe again)."""
    from slamkit.core.geometry import se3_inverse
    from slamkit.frontend.registrar import RegistrationOutcome

    def register(obs, ref, guess, timed=None, matches=None, min_inliers=0):
        a, b = obs.frame.index, ref.frame.index
        T = se3_inverse(truth[b]) @ truth[a]
        overlap = max(0.0, 1.0 - 5.0 * abs(T[0, 3]))
        return RegistrationOutcome(T, np.eye(6) * 1e4, overlap, "features", "features", n_matches=80, n_inliers=80)

    return register


def test_a_session_in_a_saved_map_starts_where_the_map_recognizes_it():
    truth = moving(6)
    saved = [keyframe(0, 100, truth[0]), keyframe(1, 101, truth[4])]
    reg_truth = {**truth, 100: truth[0], 101: truth[4]}
    index = FakeIndex(saved, alike=[(1, 0.8)])
    t = Tracker(FakeRegistrar(reg_truth), OverlapPolicy(), pipeline(), mapping(), index, KeyframeIds(2, 1))
    r = t.process(frame(3))  # the camera starts near saved keyframe 1
    assert r.tracked and r.record.relocalized_to == 1 and np.allclose(r.T_world_cam, truth[3])
    # tracked from the saved keyframe: a keyframe it makes is the map's (its segment), tied to saved keyframe 1
    kf = r.new_keyframe
    assert kf is None or (kf.kf_id == 2 and kf.segment == 0 and kf.ref_id == 1 and kf.information is not None)


def test_a_session_the_map_does_not_recognize_begins_a_segment_of_its_own():
    saved = [keyframe(0, 100, np.eye(4))]
    index = FakeIndex(saved, alike=[(0, 0.8)])
    t = Tracker(FakeRegistrar({0: np.eye(4), 100: np.eye(4)}, sees=lambda a, b: False), OverlapPolicy(), pipeline(),
                mapping(), index, KeyframeIds(1, 3))
    r = t.process(frame(0))
    kf = r.new_keyframe
    assert kf is not None and kf.kf_id == 1 and kf.segment == 3 and kf.ref_id == 0 and kf.information is None
    assert "not relocalized in the map" in r.record.note


def test_a_policy_that_raises_is_named():
    t = _tracker(moving(3))
    t.process(frame(0))

    def boom(*a):
        raise ZeroDivisionError("no overlap")

    t.policy.is_keyframe = boom
    with pytest.raises(PluginError, match=r"keyframes plugin 'fake_overlap' raised in is_keyframe\(\): ZeroDivisionError"):
        t.process(frame(1))


def test_close_ends_the_registrars_threads():
    t = _tracker(moving(2))
    t.close()
    assert t.registrar.closed


def test_a_frame_record_keeps_what_its_attempts_reported():
    from slamkit.frontend.record import FrameRecord
    from slamkit.frontend.registrar import RegistrationOutcome

    rec = FrameRecord(3, 0.1)
    rec.registered(RegistrationOutcome(None, None, 0.0, None, "features", n_matches=12, n_inliers=4,
                                       feature_failure="RANSAC found 4 inliers (< 10)"))
    rec.registered(RegistrationOutcome(None, None, 0.0, None, "identity"))  # reports no counts of its own
    row = rec.to_dict()
    assert row["n_matches"] == 12 and row["initial_guess"] == "identity" and row["status"] == "lost"
    assert rec.failure_reason() == "RANSAC found 4 inliers (< 10)"
    assert "keyframe" not in row and "new_keyframe" not in row and row["timings_ms"] == {}


def test_a_tracker_sharing_ids_whose_map_is_not_indexed_yet_starts_a_segment_at_the_origin():
    ids = KeyframeIds()
    assert ids.keyframe() == 0 and ids.segment() == 0  # another tracker's first keyframe, still in the mapper's queue
    t = Tracker(FakeRegistrar(moving(2)), OverlapPolicy(), pipeline(), mapping(), FakeIndex(alike=[]), ids)
    r = t.process(frame(0))
    kf = r.new_keyframe
    assert kf is not None and kf.kf_id == 1 and kf.segment == 1 and kf.ref_id == 0 and kf.information is None
    assert np.array_equal(kf.T_prev_kf, np.eye(4)) and "not relocalized in the map" in r.record.note
