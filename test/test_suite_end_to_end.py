"""The whole suite end to end: a scenario bag replayed live through the three nodes on a real
DDS graph and recorded, the same bag processed offline, both read back by rosbags; every ping
yields exactly one message on each profile output; a truncated bag is processed too."""
import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

PROFILES = ('wavebias/profile/attitude_corrected', 'wavebias/profile/bias_corrected', 'wavebias/profile/bias')


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    from wavebias_ros.ros.bag.scenario import write_scenario_bag
    from wavebias_ros.scenarios import simulate_scenario
    path = tmp_path_factory.mktemp('bags') / 'asv.mcap'
    write_scenario_bag(simulate_scenario('asv_down', duration=135, seed=2), path)
    params = path.parent / 'params.yaml'
    params.write_text("""
ahrs_node:
  ros__parameters:
    publish_decimation: 5
    motion_before_settled: true    # a 135 s bag: the plumbing, not the accuracy
spectrum_node:
  ros__parameters:
    window_s: 60.0
    update_s: 30.0
    platform_depth_m: 0.3
correction_node:
  ros__parameters:
    platform_depth_m: 0.3
    propulsion_mps: 0.8
""")
    return path, params


@pytest.fixture(scope='module')
def offline(short_bag, tmp_path_factory):
    """The short bag processed offline once for the module: (output path, process_bag's counts)."""
    from wavebias_ros.ros.nodes.suite import process_bag
    bag, params = short_bag
    out = tmp_path_factory.mktemp('offline') / 'out.mcap'
    return out, process_bag(bag, out, params)


def _counts(path):
    from wavebias_ros.ros.bag.bagfile import BagReader
    return Counter(m.topic for m in BagReader(path).messages())


def test_process_offline_every_ping_has_its_outputs_and_rosbags_reads_them(short_bag, offline, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from wavebias_ros.ros.nodes.suite import process_bag
    bag, params = short_bag
    out, counts = offline
    c = _counts(out)
    pings = c['adcp/pings']
    assert pings > 100
    assert all(c[t] == pings for t in PROFILES)
    assert c['wavebias/spectrum'] >= 2 and c['wavebias/attitude'] > 0 and c['wavebias/diagnostics'] > 0
    assert counts['correction_node']['dropped'] == 0
    # an independent reader sees the same topics and decodes our outputs
    seen = Counter()
    with AnyReader([Path(out)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for con, t, raw in reader.messages():
            seen[con.topic] += 1
            if con.topic == 'wavebias/profile/bias_corrected' and seen[con.topic] == pings:
                last = reader.deserialize(raw, con.msgtype)
    assert seen == c
    assert [f.name for f in last.fields][:4] == ['z', 'u', 'v', 'w']
    # deterministic: the same outputs again
    out2 = tmp_path / 'out2.mcap'
    process_bag(bag, out2, params)
    from wavebias_ros.ros.bag.bagfile import BagReader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2
    from wavebias_ros.ros.wire.pointcloud import read_cloud
    a = [read_cloud(deserialize_message(m.data, PointCloud2), required=('u',))['u']
         for m in BagReader(out).messages(['wavebias/profile/bias_corrected'])]
    b = [read_cloud(deserialize_message(m.data, PointCloud2), required=('u',))['u']
         for m in BagReader(out2).messages(['wavebias/profile/bias_corrected'])]
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))


def test_truncated_bag_is_processed_as_far_as_it_goes(short_bag, tmp_path):
    from wavebias_ros.ros.nodes.suite import process_bag
    bag, params = short_bag
    cut = tmp_path / 'cut.mcap'
    data = Path(bag).read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    counts = process_bag(cut, tmp_path / 'cut_out.mcap', params)
    assert counts['truncated_input'] and counts['read'] > 0
    c = _counts(tmp_path / 'cut_out.mcap')
    assert all(c[t] == c['adcp/pings'] for t in PROFILES)


def test_replay_with_live_nodes_records_one_output_per_ping(short_bag, offline, tmp_path, monkeypatch):
    """The live path: the bag played on a real DDS graph as fast as the graph takes (flow
    control: nothing may be lost on a slow or busy machine), through the three nodes composed
    in this process, recorded. Every ping has its outputs, and they are the offline ones: the
    same spectra and sea states, byte for byte, and the same profiles but for the pings that
    asked for a new bias prediction (live, the previous one stands in while it is computed)."""
    from wavebias_ros.ros.nodes import graph
    from wavebias_ros.cli import replay as replay_command
    from wavebias_ros.ros.bag.bagfile import BagReader
    bag, params = short_bag
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    out = tmp_path / 'live.mcap'
    domain = graph.unique_domain_id()
    parser = argparse.ArgumentParser()
    replay_command.add_arguments(parser)
    args = parser.parse_args([str(bag), '--rate', '0', '--record', str(out), '--domain-id', str(domain),
                              '--with-nodes', '--params-file', str(params), '--quiet', '--wait-timeout', '60'])
    try:
        status = replay_command.run(args)
    finally:
        graph.release_domain_id(domain)
    assert status == 0
    c = _counts(out)
    pings = c['adcp/pings']
    assert pings == _counts(bag)['adcp/pings']
    assert all(c[t] == pings for t in PROFILES), {t: c[t] for t in PROFILES}
    assert c['wavebias/spectrum'] >= 2 and c['/clock'] > 0
    assert all(c[t] == n for t, n in _counts(bag).items())           # every input recorded
    offline = offline[0]                                              # the same bag, processed offline

    def data(path, topic):
        return [bytes(m.data) for m in BagReader(path).records([topic])]
    for topic in ('wavebias/spectrum', 'wavebias/sea_state', 'wavebias/tilt_response', 'wavebias/attitude',
                  'wavebias/motion', 'wavebias/profile/attitude_corrected'):
        assert data(out, topic) == data(offline, topic), topic
    live, off = data(out, PROFILES[1]), data(offline, PROFILES[1])
    assert len(live) == len(off) == pings
    differ = sum(a != b for a, b in zip(live, off))
    assert differ <= c['wavebias/spectrum'] + 2, (differ, c['wavebias/spectrum'])
    # and `wavebias evaluate` scores the live recording as the offline one: its --skip counts
    # the data's time (header stamps), not the recording's wall-clock log times
    from wavebias_ros.cli.evaluate import evaluate, format_summary

    def lines(path, start):
        return [x for x in format_summary(evaluate(path, skip_s=30.0)).splitlines()
                if x.strip().startswith(start)]
    for start in ('attitude', 'heave', 'sea state'):
        assert lines(out, start) == lines(offline, start) != [], start
