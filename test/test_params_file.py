"""``wavebias process`` reads a parameters file as a live rclpy node does
(`suite.load_params_file`): the same parameters as a node given the file with
``--params-file`` (rcl's parser), and as rclpy's own loader
(`rclpy.parameter.parameter_dict_from_yaml_file`) but for quoted strings, on a file with a
wildcard ``/**`` section, namespaced ``/vehicle/<node>`` sections, nested ``qos_overrides``,
a quoted number and a section of another node."""
import textwrap

import pytest

from wavebias_ros.ros.nodes.processor import ParameterError
from wavebias_ros.ros.nodes.suite import SUITE, load_params_file, make_processors

NAMESPACED = textwrap.dedent("""\
    /**:
      ros__parameters:
        use_sim_time: false
        platform_depth_m: 0.5
    /vehicle/ahrs_node:
      ros__parameters:
        publish_decimation: 4
        lever_arm: [0.1, 0.0, -0.2]
        declination_deg: -3.5
        gps_aiding: true
    /vehicle/spectrum_node:
      ros__parameters:
        window_s: 300.0
        gamma: hydrostatic
    /vehicle/correction_node:
      ros__parameters:
        bin_mapping: none
        platform_depth_m: 0.3
        gamma: '-0.5'
        qos_overrides:
          /adcp/pings:
            subscription:
              depth: 50
    /vehicle/some_other_node:
      ros__parameters:
        rate: 3
    """)


BUILT_IN = {'start_type_description_service'}   # every rclpy node's own, not from the file


def _rclpy_view(path, key):
    from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python
    msgs = parameter_dict_from_yaml_file(str(path), use_wildcard=True, target_nodes=[key])
    return {k: parameter_value_to_python(m.value) for k, m in msgs.items()}


@pytest.fixture
def namespaced(tmp_path):
    path = tmp_path / 'vehicle.yaml'
    path.write_text(NAMESPACED)
    return path


def test_namespaced_and_wildcard_sections_as_rclpys_loader_reads_them(namespaced):
    got = load_params_file(namespaced)           # the namespace: the file's own, /vehicle
    assert got == load_params_file(namespaced, namespace='/vehicle')
    for name, _, _ in SUITE:
        expected = _rclpy_view(namespaced, f'/vehicle/{name}')
        if name == 'correction_node':
            # rclpy's Python loader re-reads each value from its text: the quoted '-0.5' becomes
            # a float there, while rcl (a live node, next test) keeps the string, as we do
            assert expected['gamma'] == -0.5
            expected['gamma'] = '-0.5'
        assert got[name] == expected, name
    assert got['ahrs_node']['publish_decimation'] == 4
    assert got['ahrs_node']['platform_depth_m'] == 0.5            # from /**
    assert got['correction_node']['platform_depth_m'] == 0.3      # the node's section wins
    assert got['correction_node']['qos_overrides./adcp/pings.subscription.depth'] == 50
    assert got['correction_node']['gamma'] == '-0.5'


def _live(path, namespace):
    """``{node: {parameter: value}}`` as rcl gives them to the suite's nodes started in
    ``namespace`` with ``--params-file path``."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=ctx)
    out = {}
    try:
        for name, _, _ in SUITE:
            node = rclpy.create_node(name, namespace=namespace, context=ctx,
                                     automatically_declare_parameters_from_overrides=True,
                                     start_parameter_services=False, enable_rosout=False)
            try:
                names = node.list_parameters([], 0).names
                live = {n: node.get_parameter(n).value for n in names}
            finally:
                node.destroy_node()
            out[name] = {k: (list(v) if not isinstance(v, (str, bytes)) and hasattr(v, '__len__') else v)
                         for k, v in live.items() if k not in BUILT_IN}
    finally:
        ctx.try_shutdown()
    return out


def _without_default_sim_time(live, path_text):
    """A live node always has use_sim_time (False unless the file sets it)."""
    if 'use_sim_time' not in path_text:
        for params in live.values():
            assert params.pop('use_sim_time') is False
    return live


def test_as_a_live_node_reads_the_file(namespaced):
    assert load_params_file(namespaced) == _live(namespaced, '/vehicle')


def test_the_sections_of_the_root_namespace(tmp_path):
    path = tmp_path / 'root.yaml'
    path.write_text('/**:\n  ros__parameters: {platform_depth_m: 2.0}\n'
                    'ahrs_node:\n  ros__parameters: {publish_decimation: 2}\n'
                    '/correction_node:\n  ros__parameters: {platform_depth_m: 1.0}\n')
    got = load_params_file(path)
    for name, _, _ in SUITE:
        assert got[name] == _rclpy_view(path, {'ahrs_node': 'ahrs_node', 'correction_node': '/correction_node'}
                                        .get(name, '/**')), name
    assert got['spectrum_node'] == {'platform_depth_m': 2.0}
    assert got == _without_default_sim_time(_live(path, '/'), path.read_text())


def test_wildcard_node_keys_match_as_rcl_matches_them(tmp_path):
    path = tmp_path / 'wild.yaml'
    path.write_text('/**/ahrs_node:\n  ros__parameters: {publish_decimation: 3}\n'
                    '/*/spectrum_node:\n  ros__parameters: {window_s: 200.0}\n')
    got = load_params_file(path, namespace='/vehicle')
    assert got['ahrs_node'] == {'publish_decimation': 3}
    assert got['spectrum_node'] == {'window_s': 200.0}
    assert load_params_file(path, namespace='/')['spectrum_node'] == {}     # * is one name
    for ns in ('/vehicle', '/', '/fleet/vehicle'):
        assert load_params_file(path, namespace=ns) == _without_default_sim_time(_live(path, ns), ''), ns


def test_two_namespaces_need_one_named(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text('/a/ahrs_node:\n  ros__parameters: {publish_decimation: 3}\n'
                    '/b/ahrs_node:\n  ros__parameters: {publish_decimation: 4}\n')
    with pytest.raises(ParameterError, match='several namespaces'):
        load_params_file(path)
    assert load_params_file(path, namespace='/b')['ahrs_node'] == {'publish_decimation': 4}


def test_malformed_files_are_refused(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('ahrs_node:\n  publish_decimation: 3\n')
    with pytest.raises(ParameterError, match='ros__parameters'):
        load_params_file(path)


def test_the_processors_take_the_namespaced_file(tmp_path):
    """qos_overrides are the live shell's (DDS), not the processors' parameters."""
    path = tmp_path / 'vehicle.yaml'
    path.write_text(NAMESPACED.replace('    platform_depth_m: 0.5\n', ''))   # not an AHRS parameter
    procs = make_processors(load_params_file(path), offline=True)
    assert procs[0].params['publish_decimation'] == 4
    assert procs[2].params['platform_depth_m'] == 0.3
