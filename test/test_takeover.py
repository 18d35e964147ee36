"""The takeover gate alone: when the model's deformation replaces the live estimate."""

from tadf_ros.pipeline.takeover import TakeoverGate

LIMIT_M, LIMIT_PX = 0.001, 0.6


def _feed(gate: TakeoverGate, frames: list[tuple[float, float | None]]) -> list[bool]:
    return [gate.observe(m, px, LIMIT_M, LIMIT_PX) for m, px in frames]


def test_it_waits_for_a_full_window_of_frames_in_agreement():
    gate = TakeoverGate(window_frames=3)
    assert _feed(gate, [(0.0005, 0.3)] * 4) == [False, False, True, True]
    assert gate.image_difference_px == 0.3


def test_a_3d_difference_over_the_limit_keeps_it_off_whatever_the_image_says():
    gate = TakeoverGate(window_frames=2)
    assert not any(_feed(gate, [(0.0015, 0.1)] * 5))


def test_it_hands_back_above_twice_the_3d_limit_or_1_5_x_the_image_limit():
    gate = TakeoverGate(window_frames=2)
    _feed(gate, [(0.0005, 0.3)] * 2)
    assert gate.trusted
    assert _feed(gate, [(0.0018, 0.5)]) == [True]  # within the hand-back margins
    assert _feed(gate, [(0.0021, 0.3)]) == [False]
    gate = TakeoverGate(window_frames=2)
    _feed(gate, [(0.0005, 0.3)] * 2)
    assert _feed(gate, [(0.0005, 0.95)]) == [False]  # its own frame 1.5 x off the tracks
    # taking over again needs the window's median and the frame itself within the limit
    assert _feed(gate, [(0.0005, 0.5), (0.0005, 0.5)]) == [False, True]


def test_no_point_in_common_is_no_agreement_and_a_reset_forgets_the_window():
    gate = TakeoverGate(window_frames=2)
    _feed(gate, [(0.0005, 0.3)] * 2)
    assert _feed(gate, [(float('inf'), None)]) == [False]
    gate.reset()
    assert not gate.trusted and gate.image_difference_px != gate.image_difference_px  # NaN
    assert _feed(gate, [(0.0005, 0.3)]) == [False]


def test_without_the_image_check_the_3d_agreement_decides_at_once():
    gate = TakeoverGate(window_frames=15)
    assert gate.observe(0.0005, None, LIMIT_M, 0.0)
