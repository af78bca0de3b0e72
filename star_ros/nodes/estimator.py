"""``ros2 run star_ros estimator``: online STAR phase estimation from live topics.

Subscribes to the task spec's input topics (relative names, sensor-data QoS), assembles model
steps with the same code as the trainer (star_ros.assembler), runs one ``filter_step`` per step
and publishes, per step: ``phase`` (filtered posterior over the K phases), ``phase/most_likely``,
``phase/stamped``, ``predicted_state`` (+ ``predicted_state/covariance``), and ``diagnostics``
once per ``diagnostics_period``.  Stamps come from the message headers (sim time under
``use_sim_time``), never from the wall clock.  Malformed input is counted and skipped; a missing
or invalid model file stops start-up with a one-line reason (exit status 2).  Setting
``model_file`` (or ``task_spec``) at runtime reloads the model.  ``~/reset`` (std_srvs/Trigger)
starts a new episode.

    ros2 run star_ros estimator --ros-args -p model_file:=push.npz
    ros2 run star_ros estimator --ros-args --params-file config/estimator.yaml -p use_sim_time:=true
"""
from __future__ import annotations

import array
import math
import os
import struct
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._common import (Param, StartupError, declare_parameters, default_phase_names, node_main,
                      one_line)

NAME = 'estimator'

PARAMS = (
    Param('model_file', 'string', '',
          'Model file written by the trainer (.npz). Required. Setting it at runtime reloads '
          'the model (the old one stays if the new one cannot be loaded).', read_only=False),
    Param('task_spec', 'string', '',
          'Task spec YAML (a path, or a shipped spec by name: push, mill); empty: the spec '
          'stored in the model file metadata (task_spec) by the trainer. Setting it at '
          'runtime reloads.', read_only=False),
    Param('phase_names', 'string_array', [],
          'Names of the K phases (phase/stamped names, diagnostics); empty: from the model '
          'metadata or the task spec model.phase_names, else phase_0..phase_K-1.'),
    Param('input_qos_depth', 'int', 100, 'Queue depth of the input subscriptions.', 'messages'),
    Param('input_reliability', 'string', 'best_effort',
          'Reliability of the input subscriptions (sensor-data QoS is best effort; reliable '
          'needs reliable publishers).', choices=('best_effort', 'reliable')),
    Param('output_qos_depth', 'int', 100,
          'Queue depth of the (reliable) outputs: steps a slow subscriber may lag behind '
          'before it loses any.', 'messages'),
    Param('publish_covariance', 'bool', True,
          'Publish predicted_state/covariance (n x n, row-major).'),
    Param('publish_stamped', 'bool', True,
          'Publish phase/stamped (sensor_msgs/JointState: header.stamp = step stamp, '
          'name = phase names, position = posterior).'),
    Param('diagnostics_period', 'double', 1.0, 'Period of the diagnostics message.', 's'),
    Param('max_pending_steps', 'int', 8,
          'Steps that may wait for late messages of other topics before they are resolved '
          'with what has arrived.', 'steps'),
    Param('executor', 'string', 'events',
          'rclpy executor: events (EventsExecutor driven by spin_once, cheapest) or '
          'single_threaded.', choices=('events', 'single_threaded')),
)

SUMMARY = __doc__.split('\n\n')[1]
TOPICS = """topics (relative names):
  inputs    the task spec's topics (e.g. hand_pose, desired_hand_pose, marker_pose, command)
  phase                       std_msgs/Float64MultiArray  filtered p(phase), layout dim 'phase' (K)
  phase/most_likely           std_msgs/Int32              argmax of phase
  phase/stamped               sensor_msgs/JointState      stamp, phase names, posterior
  predicted_state             std_msgs/Float64MultiArray  E[s_k+1], layout dim 'state' (n)
  predicted_state/covariance  std_msgs/Float64MultiArray  n x n, dims 'state','state'
  diagnostics                 diagnostic_msgs/DiagnosticArray
services: ~/reset (std_srvs/Trigger)"""


@dataclass
class LoadedModel:
    model: Any
    params: Any
    spec: Any
    phase_names: list
    K: int
    n: int
    m: int
    path: str
    spec_source: str
    info: dict = field(default_factory=dict)


def load_for_estimation(model_file: str, task_spec: str = '', phase_names=()) -> LoadedModel:
    """Load and check a model (+ task spec) for the estimator; StartupError with one line."""
    from star_ros.taskspec import TaskSpecError, load_task_spec
    if not model_file:
        raise StartupError('parameter model_file is not set (--ros-args -p model_file:=MODEL.npz)')
    if not os.path.isfile(model_file):
        raise StartupError(f'model file {model_file}: no such file')
    from star_ros.model import ModelFileError, filter_init, filter_step, load_model
    try:
        model = load_model(model_file)
    except ModelFileError as exc:  # its message is '<path>: <reason>'
        raise StartupError(f'model file {one_line(exc)}') from None
    except Exception as exc:
        raise StartupError(f'model file {model_file}: not a star_ros model '
                           f'({type(exc).__name__}: {one_line(exc)})') from None
    meta = model.metadata_
    try:
        if task_spec:
            spec = load_task_spec(task_spec)
            spec_source = task_spec
        elif meta.get('task_spec'):
            spec_source = f'{model_file} (metadata task_spec)'
            spec = load_task_spec(meta['task_spec'], source=spec_source)
        else:
            raise StartupError(f'model file {model_file} has no task_spec in its metadata; '
                               f'set the task_spec parameter')
        spec.require_complete()
    except TaskSpecError as exc:
        raise StartupError(one_line(exc)) from None
    params = model.params_
    K, n, m = params.n_phases, params.n_state, params.n_action
    if (n, m) != (spec.n_state, spec.n_action):
        raise StartupError(f'model file {model_file} has {n} state / {m} action dimensions but '
                           f'the task spec {spec_source} gives {spec.n_state} / {spec.n_action}')
    try:
        filter_step(params, filter_init(params), np.zeros(n), np.zeros(m))
    except Exception as exc:
        raise StartupError(f'model file {model_file}: the filter fails on a test step '
                           f'({one_line(exc)})') from None
    names = default_phase_names(K, phase_names, meta.get('phase_names'), spec.phase_names)
    info = {'model_file': os.path.abspath(model_file), 'task': spec.task,
            'task_spec': spec_source, 'n_phases': K, 'n_state': n, 'n_action': m,
            'transitions': params.kind,
            'phase_names': ','.join(names)}
    return LoadedModel(model, params, spec, names, K, n, m, model_file, spec_source, info)


_STAMP = struct.Struct('<iI')


class PackedOutput:
    """Publishes a message whose only per-step change is one float64 sequence of fixed length
    (and, if ``stamped``, ``header.stamp``).

    rclpy serializes the message once, here; per step the new values (and stamp) are spliced
    into those CDR bytes, which are published as a serialized message.  That skips converting
    and serializing the unchanged rest of the message (3-6 us per publish at 1 kHz).  A round
    trip through rclpy's deserializer checks the splice at construction; should it not give
    the message back (an encoding this does not know), the message itself is published.
    """

    def __init__(self, pub, msg, field: str, size: int, stamped: bool = False):
        from rclpy.serialization import deserialize_message, serialize_message
        self.pub, self.msg, self.field, self.stamped = pub, msg, field, stamped
        self.nbytes = 8 * size
        probes = [_STAMP.pack(1234567891, 987654321)] if stamped else []
        probes.append((np.arange(size) + math.pi).tobytes())
        self._fill(probes[-1], 1234567891_987654321)
        self._pieces = _split(bytes(serialize_message(msg)), probes)
        if self._pieces is not None:
            test = (-0.5 * np.arange(size) - 1.0).tobytes()
            self._fill(test, 7_000_000_008)
            if deserialize_message(self._pack(test, 7_000_000_008), type(msg)) != msg:
                self._pieces = None

    def _fill(self, data: bytes, stamp_ns: int) -> None:
        setattr(self.msg, self.field, array.array('d', data))
        if self.stamped:
            st = self.msg.header.stamp
            st.sec, st.nanosec = divmod(stamp_ns, 1_000_000_000)

    def _pack(self, data: bytes, stamp_ns: int) -> bytes:
        if self.stamped:
            head, mid, tail = self._pieces
            return head + _STAMP.pack(*divmod(stamp_ns, 1_000_000_000)) + mid + data + tail
        head, tail = self._pieces
        return head + data + tail

    def publish(self, data: bytes, stamp_ns: int = 0) -> None:
        """``data``: the sequence's float64 values as bytes (``ndarray.tobytes()``)."""
        if len(data) != self.nbytes:
            raise ValueError(f'{self.pub.topic_name}: {len(data)} bytes of values, '
                             f'expected {self.nbytes}')
        if self._pieces is None:
            self._fill(data, stamp_ns)
            self.pub.publish(self.msg)
        else:
            self.pub.publish(self._pack(data, stamp_ns))


def _split(raw: bytes, probes: list) -> list | None:
    """``raw`` cut around each probe (in order, each occurring exactly once), or None."""
    pieces, pos = [], 0
    for probe in probes:
        i = raw.find(probe, pos)
        if i < 0 or raw.count(probe) != 1:
            return None
        pieces.append(raw[pos:i])
        pos = i + len(probe)
    pieces.append(raw[pos:])
    return pieces


def make_node():
    from rclpy.node import Node
    from rclpy.event_handler import PublisherEventCallbacks
    from rcl_interfaces.msg import SetParametersResult
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, Int32, MultiArrayDimension
    from std_srvs.srv import Trigger

    from star_ros.assembler import Assembler
    from star_ros.model import filter_init, filter_step
    from ._common import import_msg, input_qos, output_qos

    class EstimatorNode(Node):
        def __init__(self):
            super().__init__(NAME)
            self.p = declare_parameters(self, PARAMS)
            self.activity = 0
            self.lm = load_for_estimation(self.p['model_file'], self.p['task_spec'],
                                          self.p['phase_names'])
            oq = output_qos(self.p['output_qos_depth'])
            # Optional outputs are computed and published only while someone subscribes;
            # `phase` always is.  The flags follow the publishers' matched events.
            self.want = dict.fromkeys(('stamped', 'most_likely', 'pred', 'cov'), False)
            self.pub_phase = self.create_publisher(Float64MultiArray, 'phase', oq)
            self.pub_ml = self._optional(Int32, 'phase/most_likely', oq, 'most_likely')
            self.pub_stamped = (self._optional(JointState, 'phase/stamped', oq, 'stamped')
                                if self.p['publish_stamped'] else None)
            self.pub_pred = self._optional(Float64MultiArray, 'predicted_state', oq, 'pred')
            self.pub_cov = (self._optional(Float64MultiArray, 'predicted_state/covariance', oq,
                                           'cov')
                            if self.p['publish_covariance'] else None)
            self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', oq)
            self.subs = {}
            self.counters = {'filter_errors': 0, 'non_finite_outputs': 0, 'reloads': 0,
                             'episodes': 0, 'internal_errors': 0}
            self._last_error = ''
            self._install(self.lm)
            self.create_service(Trigger, '~/reset', self._on_reset)
            self.add_on_set_parameters_callback(self._on_params)
            self._t_diag = time.monotonic()
            self._next_diag = self._t_diag + float(self.p['diagnostics_period'])
            self._steps_at_diag = 0
            self._skipped_at_diag = 0
            self.get_logger().info(
                f'model {self.lm.path}: K={self.lm.K} ({", ".join(self.lm.phase_names)}), '
                f'task {self.lm.spec.task}; inputs {", ".join(self.lm.spec.topics)}')

        def _optional(self, cls, topic, qos, key):
            """A publisher whose ``want[key]`` says whether it has a subscriber."""
            def matched(info):
                self.want[key] = info.current_count > 0
            pub = self.create_publisher(cls, topic, qos,
                                        event_callbacks=PublisherEventCallbacks(matched=matched))
            self.want[key] = pub.get_subscription_count() > 0
            return pub

        # -- model / subscriptions --------------------------------------------------------
        def _install(self, lm: LoadedModel):
            self.lm = lm
            self.asm = Assembler(lm.spec, max_pending=max(1, self.p['max_pending_steps']))
            self.fs = None
            self.steps = 0
            self.lat_us = deque(maxlen=2000)
            self.last_stamp = 0
            self.lls = deque(maxlen=2000)
            self._build_messages(lm)
            wanted = lm.spec.topics
            for t in list(self.subs):
                if t not in wanted or self.subs[t][1] != wanted[t]:
                    self.destroy_subscription(self.subs.pop(t)[0])
            iq = input_qos(self.p['input_qos_depth'], self.p['input_reliability'])
            for t, mt in wanted.items():
                if t not in self.subs:
                    self.subs[t] = (self.create_subscription(import_msg(mt), t,
                                                             self._callback(t), iq), mt)

        def _build_messages(self, lm):
            K, n = lm.K, lm.n
            m_phase = Float64MultiArray()
            m_phase.layout.dim = [MultiArrayDimension(label='phase', size=K, stride=K)]
            self.out_phase = PackedOutput(self.pub_phase, m_phase, 'data', K)
            self.m_ml = Int32()
            if self.pub_stamped is not None:
                m_st = JointState()
                m_st.name = list(lm.phase_names)
                self.out_stamped = PackedOutput(self.pub_stamped, m_st, 'position', K,
                                                stamped=True)
            m_pred = Float64MultiArray()
            m_pred.layout.dim = [MultiArrayDimension(label='state', size=n, stride=n)]
            self.out_pred = PackedOutput(self.pub_pred, m_pred, 'data', n)
            if self.pub_cov is not None:
                m_cov = Float64MultiArray()
                m_cov.layout.dim = [MultiArrayDimension(label='state', size=n, stride=n * n),
                                    MultiArrayDimension(label='state', size=n, stride=n)]
                self.out_cov = PackedOutput(self.pub_cov, m_cov, 'data', n * n)

        def _callback(self, topic):
            def cb(msg):
                t0 = time.perf_counter_ns()
                self.activity += 1
                try:
                    for step in self.asm.push(topic, 0, msg):
                        self._step(step, t0)
                except Exception as exc:   # a bug must not take the node down: count, reset
                    self.counters['internal_errors'] += 1
                    self.fs = None
                    if self.counters['internal_errors'] == 1:
                        self.get_logger().error(f'internal error on {topic}: '
                                                f'{type(exc).__name__}: {one_line(exc)}')
            return cb

        # -- per step ---------------------------------------------------------------------
        def _step(self, step, t0):
            params = self.lm.params
            fs = self.fs
            if fs is None or step.new_episode:
                fs = filter_init(params)
                self.counters['episodes'] += 1
            try:
                res = filter_step(params, fs, step.state, step.action)
            except Exception as exc:
                self.counters['filter_errors'] += 1
                self._last_error = one_line(exc)
                self.fs = None
                return
            self.fs = res.state
            self.steps += 1
            self.last_stamp = step.stamp_ns
            want = self.want
            post = res.phase_posterior
            if post is not None:
                # the posterior lies in [0, 1]: its sum is finite unless a value is not
                if not math.isfinite(sum(post.tolist())):
                    self.counters['non_finite_outputs'] += 1
                    self.fs = None          # restart the filter rather than carry NaN along
                    return
                data = post.tobytes()
                self.out_phase.publish(data)
                if want['stamped']:
                    self.out_stamped.publish(data, step.stamp_ns)
                if want['most_likely']:
                    self.m_ml.data = int(post.argmax())
                    self.pub_ml.publish(self.m_ml)
                ll = float(res.log_likelihood)
                if math.isfinite(ll):
                    self.lls.append(ll)
            if want['pred']:
                mean = res.predicted_mean
                if math.isfinite(mean.sum()):
                    self.out_pred.publish(mean.tobytes())
                else:
                    self.counters['non_finite_outputs'] += 1
            if want['cov']:
                cov = res.predicted_cov
                if math.isfinite(cov.sum()):
                    self.out_cov.publish(cov.tobytes())
                else:
                    self.counters['non_finite_outputs'] += 1
            self.lat_us.append((time.perf_counter_ns() - t0) / 1e3)

        # -- services / parameters --------------------------------------------------------
        def _on_reset(self, request, response):
            self.asm.reset()
            self.fs = None
            response.success = True
            response.message = 'filter and assembler reset; the next step starts an episode'
            return response

        def _on_params(self, params):
            changes = {p.name: p.value for p in params}
            if not ({'model_file', 'task_spec'} & set(changes)):
                return SetParametersResult(successful=True)
            mf = changes.get('model_file', self.p['model_file'])
            ts = changes.get('task_spec', self.p['task_spec'])
            try:
                lm = load_for_estimation(mf, ts, self.p['phase_names'])
            except StartupError as exc:
                self.get_logger().error(f'reload refused: {exc}')
                return SetParametersResult(successful=False, reason=str(exc))
            self.p['model_file'], self.p['task_spec'] = mf, ts
            self._install(lm)
            self.counters['reloads'] += 1
            self.get_logger().info(f'reloaded model {mf} (K={lm.K})')
            return SetParametersResult(successful=True)

        # -- diagnostics ------------------------------------------------------------------
        def tick(self, now):
            """Called by the spin loop (run_node); publishes diagnostics when due."""
            if now >= self._next_diag:
                period = float(self.p['diagnostics_period'])
                self._next_diag = max(self._next_diag + period, now + 0.5 * period)
                self._diag()

        def _diag(self):
            now = time.monotonic()
            dt = max(1e-9, now - self._t_diag)
            rate = (self.steps - self._steps_at_diag) / dt
            skipped_total = sum(self.asm.skipped.values()) + sum(self.asm.dropped_steps.values())
            new_skips = skipped_total - self._skipped_at_diag
            self._t_diag, self._steps_at_diag, self._skipped_at_diag = now, self.steps, skipped_total
            lat = np.asarray(self.lat_us) if self.lat_us else None
            kv = [('steps', self.steps), ('step_rate_hz', f'{rate:.2f}'),
                  ('episodes', self.counters['episodes'])]
            if lat is not None:
                kv += [('latency_us_p50', f'{np.percentile(lat, 50):.1f}'),
                       ('latency_us_p99', f'{np.percentile(lat, 99):.1f}'),
                       ('latency_us_max', f'{lat.max():.1f}')]
            now_ns = self.get_clock().now().nanoseconds
            if self.last_stamp and now_ns:
                kv.append(('stamp_age_ms_last', f'{(now_ns - self.last_stamp) / 1e6:.2f}'))
            kv += [('log_likelihood_last', f'{self.lls[-1]:.6g}' if self.lls else 'nan'),
                   ('log_likelihood_mean', f'{np.mean(self.lls):.6g}' if self.lls else 'nan')]
            for reason, n in sorted(self.asm.skipped.items()):
                kv.append((f'skipped_{reason}', n))
            for (topic, reason), n in sorted(self.asm.skipped_by_topic.items()):
                kv.append((f'skipped_{reason}:{topic}', n))
            for reason, n in sorted(self.asm.dropped_steps.items()):
                kv.append((f'dropped_step_{reason}', n))
            kv.append(('skipped_total', skipped_total))
            for k, v in self.counters.items():
                kv.append((k, v))
            for k, v in self.lm.info.items():
                kv.append((k, v))
            hints = self.asm.hints()
            if hints:
                kv.append(('hints', '; '.join(hints)))
            if self.counters['filter_errors'] or self.counters['internal_errors']:
                level, msg = DiagnosticStatus.ERROR, f'filter errors: {self._last_error}'
            elif new_skips:
                level, msg = DiagnosticStatus.WARN, f'{new_skips} messages/steps skipped in the last period'
            elif self.steps == 0:
                level, msg = DiagnosticStatus.WARN, 'no model step yet' + (f' ({hints[0]})' if hints else '')
            else:
                level, msg = DiagnosticStatus.OK, f'{rate:.1f} steps/s'
            st = DiagnosticStatus(level=level, name=f'{self.get_name()}: phase estimation',
                                  message=msg, hardware_id=self.lm.info['model_file'],
                                  values=[KeyValue(key=k, value=str(v)) for k, v in kv])
            arr = DiagnosticArray(status=[st])
            arr.header.stamp = self.get_clock().now().to_msg()
            self.pub_diag.publish(arr)

    return EstimatorNode()


def main(argv=None) -> int:
    return node_main(NAME, SUMMARY, PARAMS, TOPICS, make_node, argv,
                     'Parameters of `ros2 run star_ros estimator` (README.md).')


if __name__ == '__main__':
    sys.exit(main())
