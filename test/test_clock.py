"""Clocks as inputs: the manual clock of stepped tests and the rate limit on a clock."""

import pytest

from wmr_backstepping.core.clock import ManualClock, TokenBucket


def test_a_manual_clock_moves_only_when_told_and_never_back():
    clock = ManualClock(2.5)
    assert clock.now() == 2.5
    assert clock.advance(0.25) == 2.75
    assert clock.now() == 2.75
    with pytest.raises(ValueError, match='never goes back'):
        clock.advance(-0.001)
    with pytest.raises(ValueError, match='never goes back'):
        clock.advance(float('nan'))
    assert clock.now() == 2.75


def test_a_token_bucket_allows_its_burst_then_its_rate():
    clock = ManualClock()
    bucket = TokenBucket(rate=20.0, capacity=20.0, clock=clock)
    assert all(bucket.take() for _ in range(20))  # a full burst
    assert not bucket.take()
    clock.advance(0.049)
    assert not bucket.take()  # 0.98 of a token
    clock.advance(0.001)
    assert bucket.take()
    assert not bucket.take()
    clock.advance(10.0)  # refilled to its capacity, no further
    assert sum(bucket.take() for _ in range(100)) == 20
    # Over a long run, the rate: 20 per second whatever the callers' timing.
    taken = 0
    for _ in range(10000):
        clock.advance(0.001)
        taken += bucket.take()
    assert taken == pytest.approx(200, abs=1)


def test_a_token_bucket_refuses_a_rate_it_cannot_keep():
    with pytest.raises(ValueError, match='rate > 0'):
        TokenBucket(rate=0.0, capacity=5.0, clock=ManualClock())
    with pytest.raises(ValueError, match='capacity >= 1'):
        TokenBucket(rate=5.0, capacity=0.5, clock=ManualClock())
