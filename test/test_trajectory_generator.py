"""The trajectory generator's ticks under a sim clock coarser than its period, in-process."""

import copy

from graph_helpers import domain_id
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.time import Time

from wmr_backstepping.messages.conversions import reference_samples
from wmr_backstepping.nodes.trajectory_generator import TrajectoryGenerator


class StoppedClock:
    """A node clock that reads a settable time (what a /clock-driven ROS clock gives)."""

    def __init__(self) -> None:
        self.nanoseconds = 0

    def now(self) -> Time:
        return Time(nanoseconds=self.nanoseconds)


@pytest.fixture
def generator():
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(41))
    node = TrajectoryGenerator(context=context, parameter_overrides=[
        Parameter('control_period', value=0.005), Parameter('preview_steps', value=4)])
    clock = StoppedClock()
    node.get_clock = lambda: clock
    sent = []
    # What a publication serializes: the node refills one message in place.
    node.reference_pub.publish = lambda msg: sent.append(copy.deepcopy(msg))
    yield node, clock, sent
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_one_reference_per_clock_value_with_a_preview_over_the_jump(generator):
    node, clock, sent = generator
    node._tick()
    node._tick()  # the timer catching up at the same clock time: nothing new
    clock.nanoseconds = 20_000_000  # a 20 ms clock step over a 5 ms period
    node._tick()
    node._tick()
    assert len(sent) == 2
    times = [[t for t, _ in reference_samples(msg)] for msg in sent]
    assert times[0] == pytest.approx([0.0, 0.005, 0.01, 0.015, 0.02], abs=1e-12)
    assert times[1] == pytest.approx([0.02, 0.025, 0.03, 0.035, 0.04], abs=1e-12)
    # The preview point of the jumped-to instant is the sample the next message starts with.
    first, second = reference_samples(sent[0])[-1][1], reference_samples(sent[1])[0][1]
    assert first.position == pytest.approx(second.position, abs=1e-12)
    assert first.velocity == pytest.approx(second.velocity, abs=1e-12)


def test_new_subscribers_get_the_waiting_reference_until_the_first_tick(generator):
    # Under sim time the clock stands at 0 until the lock-step plant starts, and the
    # first tick would come only once it moved: each new subscriber is sent the
    # reference of the instant time stands at, so the first odoms are answered.
    node, clock, sent = generator
    subscribers = [0]
    node.reference_pub.get_subscription_count = lambda: subscribers[0]
    node._greet()
    assert sent == []
    subscribers[0] = 1
    node._greet()
    node._greet()  # nobody new
    assert len(sent) == 1
    assert [t for t, _ in reference_samples(sent[0])] == \
        pytest.approx([0.0, 0.005, 0.01, 0.015, 0.02], abs=1e-12)
    clock.nanoseconds = 20_000_000
    node._tick()
    assert node._greet_timer is None  # time runs: the ticks take over
    subscribers[0] = 2
    node._greet()
    assert len(sent) == 2  # the tick's reference only
