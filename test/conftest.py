"""Shared pytest fixtures.

``ros_context``: an initialised rclpy context on a fresh, isolated DDS domain
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a domain id in 1..100 unique to the test);
make nodes with ``ros_context.create_node(name)`` and executors with
``ros_context.create_executor(...)`` and they are destroyed / shut down after the test.
rclpy is imported only by tests that use the fixture, so the physics tests run without it.

``asv_down_600``: ten minutes of the asv_down scenario (seed 3) run through ``wavebias process``
with a short spectrum window and the delayed heave, made once for the session and read (never
written) by the tests of ``wavebias report`` and of the error budget of ``wavebias evaluate``.
"""
import pytest


@pytest.fixture
def ros_context():
    from wavebias_ros.ros.nodes import graph
    with graph.ros_context() as ctx:
        yield ctx


ASV_DOWN_600_PARAMS = """
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    delay_s: 60.0
    delayed_block_s: 20.0
spectrum_node:
  ros__parameters:
    window_s: 180.0
    update_s: 60.0
    platform_depth_m: 0.3
    gamma: hydrostatic
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
    gamma: hydrostatic
"""


@pytest.fixture(scope='session')
def asv_down_600(tmp_path_factory):
    """The processed bag (a path): spectra, bias predictions, the delayed heave, and four minutes
    of bias-corrected pings for a batch-means standard error of the mean."""
    from wavebias_ros.cli import main as wavebias
    d = tmp_path_factory.mktemp('asv_down_600')
    raw, out, params = d / 'run.mcap', d / 'out.mcap', d / 'params.yaml'
    params.write_text(ASV_DOWN_600_PARAMS)
    assert wavebias(['simulate', '--scenario', 'asv_down', '--duration', '600', '--seed', '3', '-o', str(raw)]) == 0
    assert wavebias(['process', str(raw), '-o', str(out), '--params-file', str(params), '--quiet']) == 0
    return out
