"""Following the tracker's reference, as stamps: the deformation node's protocol alone."""

from tadf_ros.pipeline.tracker_reference import TrackerReferences


def test_frames_wait_for_the_first_announced_reference_up_to_the_limit():
    references = TrackerReferences(hold_limit=2)
    assert references.hold('a') == (True, False)
    assert references.hold('b') == (True, False)
    assert references.hold('c') == (True, True)  # the oldest goes
    assert references.announce(100) == ['b', 'c']
    assert references.hold('d') == (False, False)
    assert references.latest == 100


def test_the_reference_frame_starts_and_later_frames_follow_it():
    references = TrackerReferences(4)
    references.announce(100)
    assert references.decide(100, None).starts
    later = references.decide(200, 100)
    assert not later.starts and later.error is None and later.ask_tracker_for is None
    assert references.decide(50, 100).error.cause == 'reference_unknown'


def test_a_reference_this_node_never_saw_is_asked_for_once_and_its_frames_refused():
    references = TrackerReferences(4)
    references.announce(100)
    first = references.decide(200, None)
    assert first.error.cause == 'reference_mismatch' and first.ask_tracker_for == 100
    second = references.decide(300, None)
    assert second.error.cause == 'reference_mismatch' and second.ask_tracker_for is None
    references.announce(400)  # the tracker took a new one, on request
    assert references.decide(400, None).starts
    assert references.decide(500, 400).error is None


def test_after_a_jump_back_the_same_stamp_starts_the_reference_again():
    references = TrackerReferences(4)
    references.announce(100)
    assert references.decide(100, None).starts
    references.restart()  # a bag played again: the tracker announces 100 once more
    references.announce(100)
    assert not references.decide(150, 100).starts  # not its reference frame: refused
    assert references.decide(100, 100).starts
    assert references.decide(150, 100).error is None
