"""Shared pytest fixtures.

``ros_context``: an initialised rclpy context on a fresh, isolated DDS domain
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a domain id in 1..100 unique to the test);
make nodes with ``ros_context.create_node(name)`` and executors with
``ros_context.create_executor(...)`` and they are destroyed / shut down after the test.
rclpy is imported only by tests that use the fixture, so the physics tests run without it.

``asv_down_600``: ten minutes of the asv_down scenario (seed 3) by ``wavebias simulate`` (a
path), made once for the session and read (never written) by the tests of ``wavebias report``
and of the error budget of ``wavebias evaluate``, each of which processes it with its own
parameters.
"""
import pytest


@pytest.fixture
def ros_context():
    from wavebias_ros.ros.nodes import graph
    with graph.ros_context() as ctx:
        yield ctx


@pytest.fixture(scope='session')
def asv_down_600(tmp_path_factory):
    from wavebias_ros.cli import main as wavebias
    raw = tmp_path_factory.mktemp('asv_down_600') / 'run.mcap'
    assert wavebias(['simulate', '--scenario', 'asv_down', '--duration', '600', '--seed', '3', '-o', str(raw)]) == 0
    return raw
