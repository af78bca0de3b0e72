"""The message package star_ros_interfaces as built (rosidl-generated classes) against its
contract: field names and types, CDR round trips through rclpy, and rosbags writing and reading
bags of these types with the same bytes and type hashes as ROS itself.

Needs the package built into the environment (`make venv`, or `colcon build` + sourcing).
"""
import json
import sysconfig
from pathlib import Path

import numpy as np
import pytest

from ros_helpers import REPO

try:
    import star_ros_interfaces.msg as srm
except ImportError as exc:  # a clear reason instead of a bare collection error
    raise ImportError(f'{exc}: star_ros_interfaces is not built into this environment '
                      '(make venv, or colcon build and source install/setup.bash)') from exc
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore, get_types_from_msg

PACKAGE = 'star_ros_interfaces'
MSG_DIR = REPO / 'interfaces' / PACKAGE / 'msg'

# The contract (the .msg files): field -> rosidl type, in declaration order.
CONTRACT = {
    'PhaseEstimate': {
        'header': 'std_msgs/Header', 'phase_names': 'sequence<string>',
        'posterior': 'sequence<double>', 'prior': 'sequence<double>', 'most_likely': 'int32',
        'switch_probability': 'double', 'log_likelihood': 'double', 'episode': 'uint64',
        'step': 'uint64'},
    'PhaseChange': {
        'header': 'std_msgs/Header', 'previous': 'int32', 'current': 'int32',
        'previous_name': 'string', 'current_name': 'string', 'probability': 'double',
        'episode': 'uint64', 'step': 'uint64'},
    'StatePrediction': {
        'header': 'std_msgs/Header', 'state_names': 'sequence<string>',
        'mean': 'sequence<double>', 'covariance': 'sequence<double>', 'episode': 'uint64',
        'step': 'uint64'},
    'PhasePlan': {
        'header': 'std_msgs/Header', 'phase_names': 'sequence<string>',
        'state_names': 'sequence<string>', 'action_names': 'sequence<string>',
        'horizon': 'uint32', 'actions': 'sequence<double>',
        'phase_probabilities': 'sequence<double>', 'state_means': 'sequence<double>',
        'cost': 'double', 'expected_violations': 'double'},
}


def test_the_package_has_exactly_the_contract_messages():
    assert sorted(p.stem for p in MSG_DIR.glob('*.msg')) == sorted(CONTRACT)


@pytest.mark.parametrize('name', sorted(CONTRACT))
def test_generated_fields_and_types(name):
    fields = getattr(srm, name).get_fields_and_field_types()
    assert list(fields.items()) == list(CONTRACT[name].items())


def _example(name):
    """A message of each type with every field away from its default."""
    from std_msgs.msg import Header
    header = Header(frame_id='push')
    header.stamp.sec, header.stamp.nanosec = 12, 345_000_000
    values = {
        'PhaseEstimate': dict(phase_names=['free', 'contact', 'slide'],
                              posterior=[0.1, 0.7, 0.2], prior=[0.05, 0.6, 0.35], most_likely=1,
                              switch_probability=0.125, log_likelihood=-3.5, episode=2, step=17),
        'PhaseChange': dict(previous=0, current=1, previous_name='free', current_name='contact',
                            probability=0.875, episode=2, step=17),
        'StatePrediction': dict(state_names=['x', 'y'], mean=[0.25, -1.5],
                                covariance=[1.0, 0.5, 0.5, 2.0], episode=2, step=17),
        'PhasePlan': dict(phase_names=['free', 'contact'], state_names=['x'],
                          action_names=['dx', 'dy'], horizon=2, actions=[0.1, 0.2, 0.3, 0.4],
                          phase_probabilities=[0.9, 0.1, 0.4, 0.6], state_means=[1.0, 1.5],
                          cost=4.25, expected_violations=0.5),
    }[name]
    return getattr(srm, name)(header=header, **values)


@pytest.mark.parametrize('name', sorted(CONTRACT))
def test_rclpy_serialization_round_trip(name):
    msg = _example(name)
    data = serialize_message(msg)
    back = deserialize_message(data, type(msg))
    assert back == msg
    assert back is not msg and back.header.stamp.nanosec == 345_000_000


def _registered_typestore():
    """The Jazzy typestore with the package's types parsed from the .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(MSG_DIR.glob('*.msg')):
        types.update(get_types_from_msg(path.read_text(), f'{PACKAGE}/msg/{path.stem}'))
    store.register(types)
    return store


def _as_rosbags(store, msg):
    """The rosbags message with the same field values as the rclpy message `msg`."""
    name = type(msg).__name__
    cls = store.types[f'{PACKAGE}/msg/{name}']
    header = store.types['std_msgs/msg/Header'](
        stamp=store.types['builtin_interfaces/msg/Time'](sec=msg.header.stamp.sec,
                                                         nanosec=msg.header.stamp.nanosec),
        frame_id=msg.header.frame_id)
    values = {}
    for field, kind in CONTRACT[name].items():
        if field == 'header':
            continue
        value = getattr(msg, field)
        values[field] = np.asarray(value, dtype=np.float64) if kind == 'sequence<double>' \
            else (list(value) if kind == 'sequence<string>' else value)
    return cls(header=header, **values)


def _as_rclpy(rosbags_msg, cls):
    """The rclpy message of class `cls` with the field values of a rosbags message."""
    msg = cls()
    for field, kind in CONTRACT[cls.__name__].items():
        value = getattr(rosbags_msg, field)
        if field == 'header':
            msg.header.stamp.sec, msg.header.stamp.nanosec = value.stamp.sec, value.stamp.nanosec
            msg.header.frame_id = value.frame_id
        else:
            setattr(msg, field, value.tolist() if kind == 'sequence<double>' else value)
    return msg


@pytest.mark.parametrize('name', sorted(CONTRACT))
def test_rosbags_and_rclpy_agree_on_bytes_and_type_hash(name):
    store = _registered_typestore()
    msg = _example(name)
    typename = f'{PACKAGE}/msg/{name}'
    # each side reads the other's CDR (bytes may differ only in alignment padding, which Fast
    # CDR does not zero)
    from_rosbags = store.serialize_cdr(_as_rosbags(store, msg), typename).tobytes()
    assert deserialize_message(from_rosbags, type(msg)) == msg
    from_rclpy = serialize_message(msg)
    assert len(from_rclpy) == len(from_rosbags)
    assert _as_rclpy(store.deserialize_cdr(from_rclpy, typename), type(msg)) == msg
    # the hash rosbags writes into a bag is the one rosidl generated (what ros2 bag records)
    # share/ of the prefix the imported package is installed in
    # (<prefix>/lib/python3.X/site-packages/star_ros_interfaces/msg/__init__.py)
    share = Path(srm.__file__).resolve().parents[5] / 'share' / PACKAGE
    generated = json.loads((share / 'msg' / f'{name}.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in generated['type_hashes']}
    assert store.hash_rihs01(typename) == hashes[typename]


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_rosbags_bag_of_phase_estimates(tmp_path, storage):
    """Write with the registered types; read with a typestore that never saw them: the
    definition travels in the bag, and the bytes are what rclpy deserializes."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = _registered_typestore()
    typename = f'{PACKAGE}/msg/PhaseEstimate'
    sent = [_example('PhaseEstimate') for _ in range(3)]
    for step, msg in enumerate(sent):
        msg.step = step
        msg.posterior = [0.5 - 0.1 * step, 0.25 + 0.1 * step, 0.25]
    bag = tmp_path / 'phases'
    plugin = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}[storage]
    with Writer(bag, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection('/left/phase', typename, typestore=store)
        for step, msg in enumerate(sent):
            writer.write(conn, 1_000_000_000 + step * 10_000_000,
                         store.serialize_cdr(_as_rosbags(store, msg), typename))

    fresh = get_typestore(Stores.ROS2_JAZZY)
    assert typename not in fresh.types
    with AnyReader([bag], default_typestore=fresh) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype) == ('/left/phase', typename)
        assert 'float64[] posterior' in conn.msgdef.data
        got = [(reader.deserialize(raw, conn.msgtype), raw)
               for _, _, raw in reader.messages(connections=[conn])]
    assert [m.step for m, _ in got] == [0, 1, 2]
    assert [list(m.phase_names) for m, _ in got] == [['free', 'contact', 'slide']] * 3
    assert [m.posterior.tolist() for m, _ in got] == [list(m.posterior) for m in sent]
    assert [deserialize_message(raw, srm.PhaseEstimate) for _, raw in got] == sent


def test_package_manifests():
    """Both package.xml as colcon and rosdep read them (catkin_pkg, format 3, validated)."""
    from catkin_pkg.package import parse_package
    root = parse_package(str(REPO / 'package.xml'))
    interfaces = parse_package(str(REPO / 'interfaces' / PACKAGE / 'package.xml'))
    for manifest in (root, interfaces):
        manifest.validate()
        assert manifest.package_format == 3
    assert interfaces.name == PACKAGE
    assert interfaces.get_build_type() == 'ament_cmake'
    assert [g.name for g in interfaces.member_of_groups] == ['rosidl_interface_packages']
    assert {'ament_cmake', 'rosidl_default_generators'} <= \
        {d.name for d in interfaces.buildtool_depends}
    assert {'std_msgs', 'builtin_interfaces'} <= {d.name for d in interfaces.build_depends}
    assert 'rosidl_default_runtime' in {d.name for d in interfaces.exec_depends}
    # star_ros needs the messages built first (build) and installed (exec)
    assert PACKAGE in {d.name for d in root.build_depends}
    assert PACKAGE in {d.name for d in root.exec_depends}


def _fix_exports_module():
    import importlib.util
    path = REPO / 'interfaces' / 'fix_wheel_cmake_exports.py'
    spec = importlib.util.spec_from_file_location('fix_wheel_cmake_exports', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fix_wheel_cmake_exports_rewrites_only_missing_python_and_numpy_dirs(tmp_path):
    """The Makefile's step before the message build: a wheel's export names its build host's
    headers; missing ones point here afterwards, existing and unrelated entries stay, and a
    second run changes nothing."""
    fix = _fix_exports_module()
    existing = tmp_path / 'include'
    existing.mkdir()
    export = (tmp_path / 'share' / 'std_msgs' / 'cmake' /
              'export_std_msgs__rosidl_generator_pyExport.cmake')
    export.parent.mkdir(parents=True)
    host = '/opt/python/cp311-cp311'
    export.write_text(
        'set_target_properties(std_msgs::std_msgs__rosidl_generator_py PROPERTIES\n'
        f'  INTERFACE_INCLUDE_DIRECTORIES "{host}/include/python3.11;'
        f'{host}/lib/python3.11/site-packages/numpy/_core/include;{existing};/nowhere/include"\n)\n')
    fix.main(['fix', str(tmp_path)])
    text = export.read_text()
    assert f'"{sysconfig.get_paths()["include"]};{np.get_include()};{existing};/nowhere/include"' \
        in text
    assert host not in text
    fix.main(['fix', str(tmp_path)])
    assert export.read_text() == text


def test_fix_wheel_cmake_exports_refuses_a_prefix_without_share(tmp_path):
    with pytest.raises(SystemExit, match='no share/ directory'):
        _fix_exports_module().main(['fix', str(tmp_path / 'missing')])
