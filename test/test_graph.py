"""Isolated DDS graphs: the ros_context fixture, domain separation, waiting helpers."""
import os
import time

import pytest

pytest.importorskip('rclpy')
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from wavebias_ros.ros.nodes import graph  # noqa: E402

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def test_fixture_sets_up_an_isolated_context(ros_context):
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 1 <= ros_context.domain_id <= 100
    assert ros_context.get_domain_id() == ros_context.domain_id
    assert ros_context.ok()
    node = ros_context.create_node('probe')
    assert node.context is ros_context


def test_domain_ids_are_unique_and_cleanup_is_complete():
    saved = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    with graph.ros_context() as a, graph.ros_context() as b:
        assert a.domain_id != b.domain_id
        assert 0 not in (a.domain_id, b.domain_id)
        node = a.create_node('spinner')
        ex = a.create_executor(multi_threaded=True, nodes=[node])
        thread = a.spin_in_background(ex)
        assert thread.is_alive()
    assert not a.ok() and not b.ok()
    thread.join(2.0)
    assert not thread.is_alive()
    assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == saved


def test_spin_until_and_wait_for(ros_context):
    ex = ros_context.create_executor()
    t0 = time.monotonic()
    assert graph.spin_until(ex, lambda: False, timeout=0.1) is False
    assert 0.09 <= time.monotonic() - t0 < 10.0   # waited for its timeout (more on a loaded machine)
    hits = []
    node = ros_context.create_node('timer')
    node.create_timer(0.01, lambda: hits.append(1))
    ex.add_node(node)
    assert graph.spin_until(ex, lambda: len(hits) >= 3, timeout=2.0)
    assert graph.wait_for(lambda: True, timeout=0.0)


def _talk(pub, executors, received, n=20, timeout=3.0):
    """Publish n messages while spinning; stop once ``received()`` has them all."""
    deadline = time.monotonic() + timeout
    for i in range(n):
        pub.publish(String(data=f'msg {i}'))
        for ex in executors:
            ex.spin_once(timeout_sec=0.001)
    while time.monotonic() < deadline and len(received()) < n:
        for ex in executors:
            ex.spin_once(timeout_sec=0.005)


def test_different_domains_do_not_see_each_other():
    with graph.ros_context() as a, graph.ros_context() as b, graph.ros_context() as c:
        got_a, got_b, got_c = [], [], []
        na, nb, nc = a.create_node('talker_a'), b.create_node('listener_b'), \
            c.create_node('listener_c')
        pub = na.create_publisher(String, '/iso', QOS)
        sub_a = na.create_subscription(String, '/iso', lambda m: got_a.append(m.data), QOS)
        nb.create_subscription(String, '/iso', lambda m: got_b.append(m.data), QOS)
        nc.create_subscription(String, '/iso', lambda m: got_c.append(m.data), QOS)
        ex_a, ex_b, ex_c = a.create_executor(nodes=[na]), b.create_executor(nodes=[nb]), \
            c.create_executor(nodes=[nc])
        assert graph.wait_for_matched([pub], [sub_a], timeout=5.0)
        _talk(pub, [ex_a, ex_b, ex_c], lambda: got_a)
        for _ in range(20):                   # give strays a chance to arrive
            ex_b.spin_once(timeout_sec=0.005)
            ex_c.spin_once(timeout_sec=0.005)
        assert len(got_a) == 20                # the publisher works ...
        assert got_b == [] and got_c == []     # ... but nothing crosses domains
        assert pub.get_subscription_count() == 1
        assert 'talker_a' not in nb.get_node_names()


def test_same_domain_in_two_contexts_does_communicate():
    """The positive control of the isolation test: two contexts on one domain do talk
    (over DDS between two participants, not inside one)."""
    with graph.ros_context() as a:
        with graph.ros_context(domain_id=a.domain_id) as b:
            got = []
            na, nb = a.create_node('talker'), b.create_node('listener')
            pub = na.create_publisher(String, '/same', QOS)
            sub = nb.create_subscription(String, '/same', lambda m: got.append(m.data), QOS)
            ex_a, ex_b = a.create_executor(nodes=[na]), b.create_executor(nodes=[nb])
            assert graph.wait_for_matched([pub], [sub], timeout=5.0)
            _talk(pub, [ex_a, ex_b], lambda: got)
            assert got == [f'msg {i}' for i in range(20)]


def test_domain_ids_are_claimed_across_processes():
    """An id handed out here is locked for other processes (advisory lock file)."""
    d = graph.unique_domain_id()
    try:
        assert not graph._try_lock(d)            # a second claim (any process) fails ...
    finally:
        graph.release_domain_id(d)
    assert graph._try_lock(d)                    # ... until it is released
    graph.release_domain_id(d)
