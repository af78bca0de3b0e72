"""What the plain and the managed estimator share: inputs, the per-step filter, the typed
outputs, reload/reset and diagnostics (:class:`EstimatorCore`, a mixin for an rclpy
``Node`` or ``LifecycleNode``)."""
from __future__ import annotations

import math
import time
from collections import deque

import numpy as np


from ..runtime import StartupError, declare_parameters, import_msg, one_line
from .diagnostics import DiagnosticsState, assembler_counts, latency_values
from .model import LoadedModel, load_for_estimation

INTERFACES = ('star_ros_interfaces/msg/PhaseEstimate', 'star_ros_interfaces/msg/PhaseChange',
              'star_ros_interfaces/msg/StatePrediction')


class EstimatorCore:
    """Mixin of the estimator nodes.  ``_setup`` declares the parameters; ``_open_outputs`` /
    ``_close_outputs`` create and destroy the publishers; ``_install(lm)`` (re)builds the
    assembler, the pre-serialized outputs and the input subscriptions for a loaded model;
    ``_close_inputs`` destroys the subscriptions."""

    def _setup(self, table):
        for mt in INTERFACES:       # a missing message package: one line, exit 2
            import_msg(mt)
        self.p = declare_parameters(self, table)
        self.activity = 0           # callbacks run (run_node's drain watches it)
        self.lm = None
        self.asm = None
        self.out = None
        self.fs = None
        self.subs = {}
        self.pubs = None
        self.steps = 0
        self.k = 0                  # step index within the episode
        self.last_ml = -1
        self.last_stamp = 0
        self.lat_us = deque(maxlen=2000)
        self.lls = deque(maxlen=2000)
        self.want_pred = False
        self.counters = {'episodes': 0, 'filter_errors': 0, 'internal_errors': 0,
                         'non_finite_outputs': 0, 'reloads': 0}
        self._last_error = ''
        from std_srvs.srv import Trigger
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.add_on_set_parameters_callback(self._on_params)

    # -- publishers ----------------------------------------------------------------------
    def _open_outputs(self):
        from rclpy.event_handler import PublisherEventCallbacks
        from diagnostic_msgs.msg import DiagnosticArray
        from star_ros_interfaces.msg import PhaseChange, PhaseEstimate, StatePrediction
        from ..runtime import output_qos
        oq = output_qos(self.p['output_qos_depth'])

        def matched(info):          # predicted_state is computed only while someone listens
            self.want_pred = info.current_count > 0
        pred = self.create_publisher(StatePrediction, 'predicted_state', oq,
                                     event_callbacks=PublisherEventCallbacks(matched=matched))
        self.want_pred = pred.get_subscription_count() > 0
        self.pubs = {'phase': self.create_publisher(PhaseEstimate, 'phase', oq),
                     'predicted_state': pred,
                     'phase/change': self.create_publisher(PhaseChange, 'phase/change', oq),
                     # absolute: aggregators listen on /diagnostics whatever the namespace
                     'diagnostics': self.create_publisher(DiagnosticArray, '/diagnostics', oq)}
        period = float(self.p['diagnostics_period'])
        now = time.monotonic()
        self.dstate = DiagnosticsState(now)
        self._next_diag = now + period

    def _close_outputs(self):
        for pub in (self.pubs or {}).values():
            self.destroy_publisher(pub)
        self.pubs = None
        self.out = None
        self.want_pred = False

    def _close_inputs(self):
        for sub, _ in self.subs.values():
            self.destroy_subscription(sub)
        self.subs = {}

    def _install(self, lm: LoadedModel):
        from star_ros.assembler import Assembler
        from ..runtime import input_qos
        from .outputs import EstimateOutputs
        from rclpy.serialization import deserialize_message
        self.lm = lm
        types = {t: import_msg(mt) for t, mt in lm.spec.topics.items()}
        # JointState topics are subscribed raw: the assembler reads the few values it needs
        # from the CDR bytes (rclpy's full deserialization cost more than the assembler);
        # serialized messages it does not read in place it deserializes with this
        self.asm = Assembler(lm.spec, max_pending=max(1, self.p['max_pending_steps']),
                             deserialize=lambda t, raw: deserialize_message(raw, types[t]))
        # header-less inputs (`stamp: arrival` in the spec) are stamped by the node clock
        self._arrival_topics = lm.spec.arrival_topics
        self._idle = (self.activity, time.monotonic())   # (activity seen, since) for _flush_idle
        self.fs = None
        self.out = EstimateOutputs(self.pubs['phase'], self.pubs['predicted_state'],
                                   self.pubs['phase/change'], lm.phase_names,
                                   lm.spec.state_names, lm.spec.task,
                                   self.p['publish_covariance'])
        wanted = lm.spec.topics
        for t in list(self.subs):
            if t not in wanted or self.subs[t][1] != wanted[t]:
                self.destroy_subscription(self.subs.pop(t)[0])
        iq = input_qos(self.p['input_qos_depth'], self.p['input_reliability'])
        for t, mt in wanted.items():
            if t not in self.subs:
                self.subs[t] = (self.create_subscription(types[t], t, self._callback(t), iq,
                                                         raw=t in self.asm.raw_topics), mt)

    @property
    def running(self) -> bool:
        return self.out is not None

    def _callback(self, topic):
        def cb(msg):
            t0 = time.perf_counter_ns()
            self.activity += 1
            try:
                stamp = (self.get_clock().now().nanoseconds
                         if topic in self._arrival_topics else 0)
                for step in self.asm.push(topic, stamp, msg):
                    self._step(step, t0)
            except Exception as exc:   # a bug must not take the node down: count, reset
                self.counters['internal_errors'] += 1
                self._last_error = f'internal error on {topic}: {type(exc).__name__}: ' \
                                   f'{one_line(exc)}'
                self.fs = None
                if self.counters['internal_errors'] == 1:
                    self.get_logger().error(self._last_error)
        return cb

    # -- per step ------------------------------------------------------------------------
    def _step(self, step, t0):
        online = self.lm.filter
        fs = self.fs
        if fs is None or step.new_episode:
            fs = online.initial_state()
            self.counters['episodes'] += 1
            self.k, self.last_ml = 0, -1
        try:
            res = online.update(fs, step.state, step.action)
        except Exception as exc:
            self.counters['filter_errors'] += 1
            self._last_error = one_line(exc)
            self.fs = None
            return
        post = res.phase_posterior
        # lists, not numpy calls, from here on: between 1 kHz steps the caches go cold and
        # each numpy call then costs several microseconds
        prior = res.phase_prior.tolist()
        posterior = None if post is None else post.tolist()
        # probabilities lie in [0, 1]: a sum is finite unless one of its terms is not
        check = sum(prior) + res.switch_probability + res.log_likelihood
        if posterior is not None:
            check += sum(posterior)
        if not math.isfinite(check):
            self.counters['non_finite_outputs'] += 1
            self.fs = None          # restart the filter rather than carry NaN along
            return
        self.fs = res.state
        ep, k, stamp = self.counters['episodes'], self.k, step.stamp_ns
        self.k = k + 1
        self.steps += 1
        self.last_stamp = stamp
        out = self.out
        if posterior is None:
            out.publish_estimate(stamp, res, -1, ep, k, prior)
        else:
            ml = posterior.index(max(posterior))     # the first maximum, as argmax gives
            out.publish_estimate(stamp, res, ml, ep, k, prior, posterior)
            if ml != self.last_ml:
                out.publish_change(stamp, self.last_ml, ml, posterior[ml], ep, k)
                self.last_ml = ml
            self.lls.append(res.log_likelihood)
        if self.want_pred and step.action_known:
            mean = res.predicted_mean
            cov = res.predicted_cov if out.covariance else None
            if math.isfinite(mean.sum() + (cov.sum() if cov is not None else 0.0)):
                out.publish_prediction(stamp, mean, cov, ep, k)
            else:
                self.counters['non_finite_outputs'] += 1
        self.lat_us.append((time.perf_counter_ns() - t0) / 1e3)

    # -- services / parameters -----------------------------------------------------------
    def _on_reset(self, request, response):
        if self.asm is None:
            response.success = False
            response.message = 'no model loaded (configure the node first)'
            return response
        self.asm.reset()
        self.fs = None
        response.success = True
        response.message = 'filter and assembler reset; the next step starts an episode'
        return response

    def _on_params(self, params):
        from rcl_interfaces.msg import SetParametersResult
        changes = {p.name: p.value for p in params}
        keys = ('model_file', 'task_spec', 'phase_names')
        if not set(keys) & set(changes):
            return SetParametersResult(successful=True)
        new = {k: changes.get(k, self.p[k]) for k in keys}
        new['phase_names'] = list(new['phase_names'] or [])
        if self.lm is None:         # managed node, not configured: configure will load
            self.p.update(new)
            return SetParametersResult(successful=True)
        try:
            lm = load_for_estimation(new['model_file'], new['task_spec'], new['phase_names'])
        except StartupError as exc:
            self.get_logger().error(f'parameter change refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self.p.update(new)
        self.lm = lm
        if self.running:
            self._install(lm)
        self.counters['reloads'] += 1
        self.get_logger().info(f'reloaded model {lm.path} (K={lm.K}, phases '
                               f'{", ".join(lm.phase_names)})')
        return SetParametersResult(successful=True)

    # -- diagnostics ---------------------------------------------------------------------
    def tick(self, now):
        """Called by the spin loop (run_node) after every event; publishes diagnostics when
        due.  Cheap when nothing is due: at 1 kHz it runs once per input message."""
        if self.out is None:        # not running
            return
        if self.activity != self._idle[0]:      # inputs flow: _flush_idle has nothing to do
            self._idle = (self.activity, now)
        else:
            self._flush_idle(now)
        if self.out is not None and now >= self._next_diag:
            period = float(self.p['diagnostics_period'])
            self._next_diag = max(self._next_diag + period, now + 0.5 * period)
            self.pubs['diagnostics'].publish(self.diagnostics(now, period))

    def _flush_idle(self, now):
        """When the inputs have been quiet for longer than the spec's episode_gap (monotonic
        time, whatever the stamps' clock), resolve what still waits: steps waiting for late
        topics and the last step of a set-point action, which only the next set-point would
        complete (its action is then unknown: no prediction is published for it)."""
        seen, since = self._idle
        if self.activity != seen:
            self._idle = (self.activity, now)
        elif since is not None and now - since > self.lm.spec.episode_gap:
            self._idle = (seen, None)           # once per quiet spell
            t0 = time.perf_counter_ns()
            for step in self.asm.flush():
                self._step(step, t0)

    def diagnostics(self, now, period):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        counts = assembler_counts(self.asm)
        hints = self.asm.hints()
        c = self.counters
        level, message, rate = self.dstate.update(
            now, period, self.steps, c['filter_errors'] + c['internal_errors'],
            counts['skipped_total'], counts['missed_steps'], c['non_finite_outputs'],
            self._last_error, hints[0] if hints else '')
        kv = {'steps': self.steps, 'step_rate_hz': f'{rate:.2f}', **latency_values(self.lat_us)}
        clock_ns = self.get_clock().now().nanoseconds
        if self.last_stamp and clock_ns:
            kv['stamp_age_ms_last'] = f'{(clock_ns - self.last_stamp) / 1e6:.2f}'
        kv['log_likelihood_last'] = f'{self.lls[-1]:.6g}' if self.lls else 'nan'
        kv['log_likelihood_mean'] = f'{np.mean(self.lls):.6g}' if self.lls else 'nan'
        kv.update(counts)
        kv.update(c)
        kv['last_error'] = self._last_error
        kv.update(self.lm.info)
        if hints:
            kv['hints'] = '; '.join(hints)
        st = DiagnosticStatus(level=bytes([level]),
                              name=f'{self.get_fully_qualified_name()}: phase estimation',
                              message=message, hardware_id=self.p['hardware_id'],
                              values=[KeyValue(key=k, value=str(v)) for k, v in kv.items()])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        return arr
