import pytest

from tadf_ros.pipeline.sync import ApproximateTimeSync

MS = 1_000_000


def _sync(streams=('image', 'depth', 'mask'), **kwargs):
    emitted = []
    jumps = []
    sync = ApproximateTimeSync(
        streams,
        lambda stamp, msgs: emitted.append((stamp, msgs)),
        on_time_jump=lambda old, new: jumps.append((old, new)),
        **kwargs,
    )
    return sync, emitted, jumps


def test_sets_form_whatever_the_arrival_order():
    sync, emitted, _ = _sync()
    sync.add('depth', 100 * MS, 'd1')
    sync.add('image', 166 * MS, 'i2')
    sync.add('mask', 100 * MS, 'm1')
    sync.add('image', 100 * MS, 'i1')
    assert emitted == [(100 * MS, {'image': 'i1', 'depth': 'd1', 'mask': 'm1'})]
    sync.add('mask', 167 * MS, 'm2')
    sync.add('depth', 165 * MS, 'd2')
    assert emitted[-1] == (166 * MS, {'image': 'i2', 'depth': 'd2', 'mask': 'm2'})
    assert sync.counters.emitted == 2


def test_slop_is_respected_and_the_closest_message_wins():
    sync, emitted, _ = _sync(('image', 'depth'), slop_ns=5 * MS)
    sync.add('depth', 94 * MS, 'far')
    sync.add('image', 100 * MS, 'i')
    assert emitted == []
    sync.add('depth', 103 * MS, 'near')
    sync.add('depth', 98 * MS, 'nearest')
    assert emitted == [(100 * MS, {'image': 'i', 'depth': 'near'})]


def test_an_image_that_never_matches_is_dropped_when_a_newer_one_does():
    sync, emitted, _ = _sync(('image', 'depth'))
    sync.add('image', 100 * MS, 'lonely')
    sync.add('image', 166 * MS, 'i2')
    sync.add('depth', 166 * MS, 'd2')
    assert [stamp for stamp, _ in emitted] == [166 * MS]
    assert sync.counters.dropped_unmatched == 1
    sync.add('depth', 100 * MS, 'late')
    assert len(emitted) == 1


def test_queues_are_bounded():
    sync, emitted, _ = _sync(('image', 'depth'), queue_size=3)
    for i in range(10):
        sync.add('image', i * 66 * MS, f'i{i}')
    assert sync.counters.dropped_queue_full == 7
    assert sync.waiting_for() == ['depth']
    sync.add('depth', 9 * 66 * MS, 'd9')
    assert [m['image'] for _, m in emitted] == ['i9']


def test_a_loop_that_jumps_back_in_time_starts_over():
    sync, emitted, jumps = _sync(('image', 'depth'))
    for i in range(6):
        sync.add('image', (1000 + i) * MS * 66, 'i')
        sync.add('depth', (1000 + i) * MS * 66, 'd')
    for i in range(3):  # three rising stamps behind the last set: a new timeline
        sync.add('depth', (1000 + i) * MS * 66, f'again {i}')
        assert not jumps
        sync.add('image', (1000 + i) * MS * 66, f'again {i}')
    assert jumps == [(1005 * MS * 66, 1000 * MS * 66)]
    assert [m for _, m in emitted[6:]] == [
        {'image': f'again {i}', 'depth': f'again {i}'} for i in range(3)
    ]
    assert sync.counters.time_jumps_back == 1 and sync.counters.dropped_stale == 0


def test_one_glitching_stamp_is_stale_and_the_timeline_goes_on():
    sync, emitted, jumps = _sync(('image', 'depth'))
    stamps = [(1000 + i) * MS * 66 for i in range(6)]
    for index, stamp in enumerate(stamps):
        if index == 3:
            sync.add('image', 0, 'zero')
            sync.add('depth', stamp - 3600 * 10**9, 'an hour back')
        if index == 4:
            sync.add('image', stamps[3], 'duplicate')
        sync.add('image', stamp, 'i')
        sync.add('depth', stamp, 'd')
    assert not jumps and [stamp for stamp, _ in emitted] == stamps
    assert sync.counters.dropped_stale == 3


def test_a_missing_stream_is_reported_and_nothing_is_emitted():
    sync, emitted, _ = _sync()
    for i in range(4):
        sync.add('image', i * MS * 66, 'i')
        sync.add('depth', i * MS * 66, 'd')
    assert emitted == [] and sync.waiting_for() == ['mask']


def test_bad_arguments():
    with pytest.raises(ValueError, match='queue_size'):
        _sync(queue_size=0)
    sync, _, _ = _sync()
    with pytest.raises(KeyError, match='nope'):
        sync.add('nope', 0, None)
