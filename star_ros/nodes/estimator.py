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
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._common import Param, StartupError, declare_parameters, node_main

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
    except ModelFileError as exc:
        raise StartupError(f'model file {model_file}: {_one_line(exc)}') from None
    except Exception as exc:
        raise StartupError(f'model file {model_file}: not a star_ros model '
                           f'({type(exc).__name__}: {_one_line(exc)})') from None
    meta = dict(model.metadata_ or {})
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
        raise StartupError(_one_line(exc)) from None
    params = model.params_
    K, n, m = params.n_phases, params.n_state, params.n_action
    if (n, m) != (spec.n_state, spec.n_action):
        raise StartupError(f'model file {model_file} has {n} state / {m} action dimensions but '
                           f'the task spec {spec_source} gives {spec.n_state} / {spec.n_action}')
    try:
        filter_step(params, filter_init(params), np.zeros(n), np.zeros(m))
    except Exception as exc:
        raise StartupError(f'model file {model_file}: the filter fails on a test step '
                           f'({_one_line(exc)})') from None
    names = list(phase_names) or list(meta.get('phase_names') or []) or (spec.phase_names or [])
    if len(names) != K:
        names = [f'phase_{i}' for i in range(K)]
    info = {'model_file': os.path.abspath(model_file), 'task': spec.task,
            'task_spec': spec_source, 'n_phases': K, 'n_state': n, 'n_action': m,
            'transitions': params.kind,
            'phase_names': ','.join(names)}
    return LoadedModel(model, params, spec, names, K, n, m, model_file, spec_source, info)


def _one_line(exc) -> str:
    return ' '.join(str(exc).split())


def _f64(a: np.ndarray) -> array.array:
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return out


def make_node():
    from rclpy.node import Node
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
            self.pub_phase = self.create_publisher(Float64MultiArray, 'phase', oq)
            self.pub_ml = self.create_publisher(Int32, 'phase/most_likely', oq)
            self.pub_stamped = (self.create_publisher(JointState, 'phase/stamped', oq)
                                if self.p['publish_stamped'] else None)
            self.pub_pred = self.create_publisher(Float64MultiArray, 'predicted_state', oq)
            self.pub_cov = (self.create_publisher(Float64MultiArray, 'predicted_state/covariance', oq)
                            if self.p['publish_covariance'] else None)
            self.pub_diag = self.create_publisher(DiagnosticArray, 'diagnostics', oq)
            self.subs = {}
            self.counters = {'filter_errors': 0, 'non_finite_outputs': 0, 'reloads': 0,
                             'episodes': 0, 'internal_errors': 0}
            self._install(self.lm)
            self.create_service(Trigger, '~/reset', self._on_reset)
            self.add_on_set_parameters_callback(self._on_params)
            self._t_diag = time.monotonic()
            self._refresh_wanted()
            self._next_diag = self._t_diag + float(self.p['diagnostics_period'])
            self._steps_at_diag = 0
            self._skipped_at_diag = 0
            self.get_logger().info(
                f'model {self.lm.path}: K={self.lm.K} ({", ".join(self.lm.phase_names)}), '
                f'task {self.lm.spec.task}; inputs {", ".join(self.lm.spec.topics)}')

        # -- model / subscriptions --------------------------------------------------------
        def _install(self, lm: LoadedModel):
            self.lm = lm
            self.asm = Assembler(lm.spec, max_pending=max(1, self.p['max_pending_steps']))
            self.fs = None
            self.k = 0
            self.steps = 0
            self.lat_us = deque(maxlen=2000)
            self.last_stamp = 0
            self.lls = deque(maxlen=2000)
            self.last_ll = float('nan')
            self._build_messages(lm)
            wanted = lm.spec.input_topics()
            for t in list(self.subs):
                if t not in wanted or self.subs[t][1] != wanted[t]:
                    self.destroy_subscription(self.subs.pop(t)[0])
            iq = input_qos(self.p['input_qos_depth'], self.p['input_reliability'])
            for t, mt in wanted.items():
                if t not in self.subs:
                    self.subs[t] = (self.create_subscription(import_msg(mt), t,
                                                             self._callback(t), iq), mt)

        def _build_messages(self, lm):
            self.m_phase = Float64MultiArray()
            self.m_phase.layout.dim = [MultiArrayDimension(label='phase', size=lm.K, stride=lm.K)]
            self.m_ml = Int32()
            self.m_st = JointState()
            self.m_st.name = list(lm.phase_names)
            self.m_pred = Float64MultiArray()
            self.m_pred.layout.dim = [MultiArrayDimension(label='state', size=lm.n, stride=lm.n)]
            self.m_cov = Float64MultiArray()
            self.m_cov.layout.dim = [
                MultiArrayDimension(label='state', size=lm.n, stride=lm.n * lm.n),
                MultiArrayDimension(label='state', size=lm.n, stride=lm.n)]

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
                                                f'{type(exc).__name__}: {_one_line(exc)}')
            return cb

        # -- per step ---------------------------------------------------------------------
        def _step(self, step, t0):
            lm = self.lm
            if step.new_episode or self.fs is None:
                self.fs = filter_init(lm.params)
                self.counters['episodes'] += 1
            try:
                res = filter_step(lm.params, self.fs, step.state, step.action)
            except Exception as exc:
                self.counters['filter_errors'] += 1
                self._last_error = _one_line(exc)
                self.fs = None
                return
            self.fs = res.state
            self.steps += 1
            self.last_stamp = step.stamp_ns
            self._refresh_wanted()           # ~1 us per output: exact, no stale flags
            post = res.phase_posterior
            if post is not None:
                post = np.asarray(post, dtype=float)
                if post.shape != (lm.K,) or not math.isfinite(post.sum()):
                    self.counters['non_finite_outputs'] += 1
                    self.fs = None          # restart the filter rather than carry NaN along
                    return
                data = _f64(post)
                self.m_phase.data = data
                self.pub_phase.publish(self.m_phase)
                if self.want['stamped']:
                    st = self.m_st.header.stamp
                    st.sec, st.nanosec = divmod(step.stamp_ns, 1_000_000_000)
                    self.m_st.position = data
                    self.pub_stamped.publish(self.m_st)
                if self.want['most_likely']:
                    self.m_ml.data = int(post.argmax())
                    self.pub_ml.publish(self.m_ml)
                ll = float(res.log_likelihood)
                if math.isfinite(ll):
                    self.last_ll = ll
                    self.lls.append(ll)
            if self.want['pred']:
                mean = np.asarray(res.predicted_mean, dtype=float)
                if math.isfinite(mean.sum()):
                    self.m_pred.data = _f64(mean)
                    self.pub_pred.publish(self.m_pred)
                else:
                    self.counters['non_finite_outputs'] += 1
            if self.want['cov']:
                cov = np.asarray(res.predicted_cov, dtype=float)
                if math.isfinite(cov.sum()):
                    self.m_cov.data = _f64(cov.reshape(-1))
                    self.pub_cov.publish(self.m_cov)
                else:
                    self.counters['non_finite_outputs'] += 1
            self.lat_us.append((time.perf_counter_ns() - t0) / 1e3)

        def _refresh_wanted(self):
            """Optional outputs are computed and published only while someone subscribes;
            `phase` always is."""
            self.want = {
                'stamped': self.pub_stamped is not None and self.pub_stamped.get_subscription_count() > 0,
                'most_likely': self.pub_ml.get_subscription_count() > 0,
                'pred': self.pub_pred.get_subscription_count() > 0,
                'cov': self.pub_cov is not None and self.pub_cov.get_subscription_count() > 0,
            }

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
            kv += [('log_likelihood_last', f'{self.last_ll:.6g}'),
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
                level, msg = DiagnosticStatus.ERROR, f'filter errors: {getattr(self, "_last_error", "")}'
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
