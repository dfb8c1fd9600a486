"""Shared pytest fixtures.

``ros_context``: an initialised rclpy context on a fresh, isolated DDS domain
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a domain id in 1..100 unique to the test);
make nodes with ``ros_context.create_node(name)`` and executors with
``ros_context.create_executor(...)`` and they are destroyed / shut down after the test.
rclpy is imported only by tests that use the fixture, so the physics tests run without it.
"""
import pytest


@pytest.fixture
def ros_context():
    from wavebias_ros.ros.nodes import graph
    with graph.ros_context() as ctx:
        yield ctx
