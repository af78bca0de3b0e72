"""The parameter services of every node answer for every declared parameter, as ``ros2 param
dump/get/describe/set/load`` call them (no ros2cli needed: the same services from rclpy).

A parameter declared by type without a value makes rclpy answer ``get_parameters`` with
nothing for the whole request, so ``ros2 param dump`` printed ``ros__parameters: {}``; empty
lists must keep their declared array type whichever way they arrive (``[]`` in a params file,
``ros2 param set NODE NAME []`` which sends a bool array).
"""
from __future__ import annotations

import array
import shutil

import pytest
import yaml

from ros_helpers import PY, REPO, ros_env, start, stop

pytestmark = pytest.mark.dds

rclpy = pytest.importorskip('rclpy')


def _node_args(name, tiny_model, push_model, out):
    """(module, ros args) of each node with what it needs to start."""
    return {
        'estimator': ('star_ros.nodes.estimator', ['-p', f'model_file:={tiny_model}']),
        'lifecycle_estimator': ('star_ros.nodes.estimator.lifecycle',
                                ['-p', f'model_file:={tiny_model}']),
        'recorder': ('star_ros.nodes.recorder', ['-p', 'task_spec:=push', '-p',
                                                 f'output:={out / "bag"}']),
        'controller': ('star_ros.nodes.controller', ['-p', f'model_file:={push_model}']),
    }[name]


def _table(name):
    import importlib
    module = {'estimator': 'estimator', 'lifecycle_estimator': 'estimator.lifecycle',
              'recorder': 'recorder', 'controller': 'controller'}[name]
    return importlib.import_module(f'star_ros.nodes.{module}').PARAMS


class Client:
    """Calls a node's parameter services like ros2param does."""

    def __init__(self, node_name):
        from rcl_interfaces.srv import (DescribeParameters, GetParameters, ListParameters,
                                        SetParameters)
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node('param_client', context=self.ctx)
        self.target = node_name
        self.srv = {kind: self.node.create_client(t, f'/{node_name}/{kind}')
                    for kind, t in (('get_parameters', GetParameters),
                                    ('list_parameters', ListParameters),
                                    ('describe_parameters', DescribeParameters),
                                    ('set_parameters', SetParameters))}

    def call(self, kind, **fields):
        from rclpy.executors import SingleThreadedExecutor
        cli = self.srv[kind]
        assert cli.wait_for_service(timeout_sec=20), f'/{self.target}/{kind} not available'
        req = cli.srv_type.Request(**fields)
        fut = cli.call_async(req)
        ex = SingleThreadedExecutor(context=self.ctx)
        ex.add_node(self.node)
        ex.spin_until_future_complete(fut, timeout_sec=20)
        ex.remove_node(self.node)
        assert fut.done(), f'/{self.target}/{kind}: no answer'
        return fut.result()

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def _value(pv):
    """A ParameterValue as the Python value ros2 param dump writes."""
    from rcl_interfaces.msg import ParameterType as T
    field = {T.PARAMETER_BOOL: 'bool_value', T.PARAMETER_INTEGER: 'integer_value',
             T.PARAMETER_DOUBLE: 'double_value', T.PARAMETER_STRING: 'string_value',
             T.PARAMETER_BYTE_ARRAY: 'byte_array_value', T.PARAMETER_BOOL_ARRAY: 'bool_array_value',
             T.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
             T.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
             T.PARAMETER_STRING_ARRAY: 'string_array_value'}[pv.type]
    v = getattr(pv, field)
    return list(v) if isinstance(v, (list, tuple, array.array)) else v


_TYPES = {'string': 4, 'int': 2, 'double': 3, 'bool': 1, 'string_array': 9,
          'double_array': 8, 'int_array': 7}


def _answers(client):
    names = list(client.call('list_parameters').result.names)
    got = client.call('get_parameters', names=names).values
    desc = client.call('describe_parameters', names=names).descriptors
    return names, got, desc


def _dump(name, names, got) -> dict:
    return {f'/{name}': {'ros__parameters': {n: _value(v) for n, v in zip(names, got)}}}


@pytest.mark.parametrize('name', ['estimator', 'lifecycle_estimator', 'recorder', 'controller'])
def test_every_parameter_answers_and_a_dump_round_trips(name, tiny_model, push_model, tmp_path):
    module, args = _node_args(name, tiny_model, push_model, tmp_path)
    env = ros_env(tmp_path)
    table = _table(name)
    proc = start([PY, '-m', module, '--ros-args', *args], env)
    node = 'estimator' if name == 'lifecycle_estimator' else name   # the same node name
    client = Client(node)
    try:
        names, got, desc = _answers(client)
        assert len(got) == len(names), f'get_parameters answered {len(got)} of {len(names)}'
        for p in table:
            assert p.name in names, f'{p.name} not listed'
            i = names.index(p.name)
            assert got[i].type == desc[i].type == _TYPES[p.type], (p.name, got[i].type)
        dump = _dump(node, names, got)
    finally:
        rc, out, err = stop(proc)
        client.close()
    assert rc == 0, err
    dumped = tmp_path / 'dump.yaml'
    dumped.write_text(yaml.safe_dump(dump))
    shutil.rmtree(tmp_path / 'bag', ignore_errors=True)   # the recorder writes a new bag
    # the dump back through --params-file: the same values, the same types
    proc = start([PY, '-m', module, '--ros-args', *args, '--params-file', str(dumped)], env)
    client = Client(node)
    try:
        names2, got2, _ = _answers(client)
        again = _dump(node, names2, got2)
    finally:
        rc, out, err = stop(proc)
        client.close()
    assert rc == 0, err
    assert again == dump
    for p in table:
        i = names2.index(p.name)
        assert got2[i].type == _TYPES[p.type], (p.name, got2[i].type)


def test_set_empty_list_and_load_of_the_shipped_yaml(tiny_model, tmp_path):
    """``ros2 param set /estimator phase_names []`` (a bool array []) is taken as a string
    array; ``ros2 param load`` of config/estimator.yaml sets every changeable parameter and
    refuses the read-only ones with the reason."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from star_ros.nodes.estimator import PARAMS
    env = ros_env(tmp_path)
    proc = start([PY, '-m', 'star_ros.nodes.estimator', '--ros-args', '-p',
                  f'model_file:={tiny_model}', '-p', 'phase_names:=[a,b]'], env)
    client = Client('estimator')
    try:
        before = client.call('get_parameters', names=['phase_names']).values[0]
        assert list(before.string_array_value) == ['a', 'b']
        res = client.call('set_parameters', parameters=[Parameter(
            name='phase_names', value=ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY))])
        assert res.results[0].successful, res.results[0].reason
        after = client.call('get_parameters', names=['phase_names']).values[0]
        assert after.type == ParameterType.PARAMETER_STRING_ARRAY
        assert list(after.string_array_value) == []
        # ros2 param load: the shipped file (with a model: it names none) read as ros2param
        # reads it, one set_parameters request
        from rclpy.parameter import parameter_dict_from_yaml_file
        shipped = yaml.safe_load((REPO / 'config' / 'estimator.yaml').read_text())
        shipped['/**']['ros__parameters']['model_file'] = str(tiny_model)
        loaded = tmp_path / 'estimator.yaml'
        loaded.write_text(yaml.safe_dump(shipped))
        params = list(parameter_dict_from_yaml_file(str(loaded), True).values())
        assert {p.name for p in params} == {p.name for p in PARAMS}
        res = client.call('set_parameters', parameters=params)
        changeable = {p.name for p in PARAMS if not p.read_only}
        for p, r in zip(params, res.results):
            if p.name in changeable:
                assert r.successful, (p.name, r.reason)
            else:
                assert not r.successful and 'read-only' in r.reason, (p.name, r.reason)
    finally:
        rc, out, err = stop(proc)
        client.close()
    assert rc == 0, err
