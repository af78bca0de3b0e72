"""What the plain and the managed estimator share: inputs, the typed outputs, reload/reset,
diagnostics and the checks of the graph (:class:`EstimatorCore`, a mixin for an rclpy
``Node`` or ``LifecycleNode``).  The per-step logic is
:class:`star_ros.estimation.PhaseEstimator` (no rclpy); this module wires it to rclpy."""
from __future__ import annotations

import time
from collections import deque

from star_ros.estimation import DiagnosticsState, PhaseEstimator, duplicate_problem
from star_ros.estimation.node_status import NodeView, estimator_status

from ..runtime import StartupError, declare_parameters, diagnostic_array, import_msg, one_line
from .model import LoadedModel, load_for_estimation
from .startup import end_wait

# seconds after start-up at which the graph is checked for a namesake, then every GRAPH_EVERY
GRAPH_CHECKS = (0.5, 1.5, 3.0, 6.0)
GRAPH_EVERY = 10.0

INTERFACES = ('star_ros/msg/PhaseEstimate', 'star_ros/msg/PhaseChange',
              'star_ros/msg/StatePrediction')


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
        self.estimator: PhaseEstimator | None = None    # the per-step logic (no rclpy)
        self.subs = {}
        self.pubs = None
        self.lat_us = deque(maxlen=2000)
        self.want_pred = False
        self.counters = {'internal_errors': 0, 'reloads': 0, 'node_clock_jumps_back': 0}
        self._last_error = ''
        self._started = time.monotonic()
        self._graph_checks = 0
        self._duplicate = ''        # another node of this name, in words ('' if none)
        self._last_clock_ns = 0
        self._wait = None           # the inputs wait for subscribers of phase (OutputWait)
        from std_srvs.srv import Trigger
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.add_on_set_parameters_callback(self._on_params)

    # -- publishers ----------------------------------------------------------------------
    def _open_outputs(self):
        from rclpy.event_handler import PublisherEventCallbacks
        from diagnostic_msgs.msg import DiagnosticArray
        from star_ros.msg import PhaseChange, PhaseEstimate, StatePrediction
        from ..runtime import output_qos
        oq = output_qos(self.p['output_qos_depth'])

        def matched(info):          # predicted_state is computed only while someone listens
            self.want_pred = info.current_count > 0
            if self.estimator is not None:
                self.estimator.want_prediction = self.want_pred
        # a managed node's publishers are lifecycle publishers: they stay in the graph while
        # the node is inactive and publish only while it is active
        create = getattr(self, 'create_lifecycle_publisher', self.create_publisher)
        pred = create(StatePrediction, 'predicted_state', oq,
                      event_callbacks=PublisherEventCallbacks(matched=matched))
        self.want_pred = pred.get_subscription_count() > 0
        self.pubs = {'phase': create(PhaseEstimate, 'phase', oq),
                     'predicted_state': pred,
                     'phase/change': create(PhaseChange, 'phase/change', oq),
                     # absolute: aggregators listen on /diagnostics whatever the namespace
                     'diagnostics': create(DiagnosticArray, '/diagnostics', oq)}
        period = float(self.p['diagnostics_period'])
        now = time.monotonic()
        self.dstate = DiagnosticsState(now)
        self._next_diag = now + period

    def _close_outputs(self):
        destroy = getattr(self, 'destroy_lifecycle_publisher', self.destroy_publisher)
        for pub in (self.pubs or {}).values():
            destroy(pub)
        self.pubs = None
        self.out = None
        self.want_pred = False
        if self.estimator is not None:
            self.estimator.want_prediction = False

    def _close_inputs(self):
        for sub, _ in self.subs.values():
            self.destroy_subscription(sub)
        self.subs = {}

    def _install(self, lm: LoadedModel):
        from star_ros.assembler import Assembler
        from ..runtime import input_qos
        from rclpy.serialization import deserialize_message
        self.lm = lm
        self.get_logger().debug(
            f'model {lm.path} loaded: K={lm.K}, {lm.n} state / {lm.m} action dimensions, '
            f'task spec {lm.spec_source}, inputs '
            + ', '.join(f'{t} ({mt})' for t, mt in lm.spec.topics.items()))
        wanted = dict(lm.spec.topics)
        if lm.spec.episode_marker is not None:      # a message on it ends the episode
            wanted[lm.spec.episode_marker[0]] = lm.spec.episode_marker[1]
        types = {t: import_msg(mt) for t, mt in wanted.items()}
        # JointState topics are subscribed raw: the assembler reads the few values it needs
        # from the CDR bytes (rclpy's full deserialization cost more than the assembler);
        # serialized messages it does not read in place it deserializes with this
        self.asm = Assembler(lm.spec, max_pending=max(1, self.p['max_pending_steps']),
                             deserialize=lambda t, raw: deserialize_message(raw, types[t]))
        # header-less inputs (`stamp: arrival` in the spec) are stamped by the node clock
        self._arrival_topics = lm.spec.arrival_topics
        self._idle = (self.activity, time.monotonic())   # (activity seen, since) for _flush_idle
        self.out = self._outputs(lm, lm.spec.output_frame or '')
        if self.estimator is None:
            self.estimator = PhaseEstimator(lm.filter, self.out)
        else:                       # a reload or a reactivation: the counters go on
            self.estimator.filter, self.estimator.outputs = lm.filter, self.out
            self.estimator.reset()
        self.estimator.want_prediction = self.want_pred
        for t in list(self.subs):
            if t not in wanted or self.subs[t][1] != wanted[t]:
                self.destroy_subscription(self.subs.pop(t)[0])
        iq = input_qos(self.p['input_qos_depth'], self.p['input_reliability'])
        for t, mt in wanted.items():
            if t not in self.subs:
                self.subs[t] = (self._subscribe(types[t], t, iq), mt)

    def _subscribe(self, msg_type, topic, qos):
        """A subscription whose middleware message-lost events reach the assembler (Fast DDS
        reports messages lost on the wire, not those dropped from a full history queue),
        and whose messages' DDS publication sequence numbers count every message lost
        before the node, under either executor (``sequence.py``)."""
        from rclpy.event_handler import SubscriptionEventCallbacks
        from .sequence import SequenceCount, with_drain, with_info
        publishers = {'n': 0}
        made = {}

        def lost(info):
            self.activity += 1
            if self.asm is not None:
                self.asm.note_lost(topic, int(info.total_count_change))

        def matched(info):
            publishers['n'] = info.current_count
        events = SubscriptionEventCallbacks(message_lost=lost, matched=matched)
        count = SequenceCount(lambda n: self.asm.note_sequence_gap(topic, n),
                              lambda: self.asm.time.note_lost(), lambda: publishers['n'])
        cb = self._callback(topic)
        cb = (with_info(count, cb) if self.p['executor'] == 'single_threaded'
              else with_drain(count, cb, lambda: made.get('sub')))
        made['sub'] = self.create_subscription(msg_type, topic, cb, qos,
                                               raw=topic in self.asm.raw_topics,
                                               event_callbacks=events)
        return made['sub']

    @property
    def steps(self) -> int:
        """Estimates published since start (the PhaseEstimator's count)."""
        return self.estimator.steps if self.estimator is not None else 0

    def _outputs(self, lm: LoadedModel, frame: str):
        """The output messages (EstimateOutputs), stamped with ``frame``: the spec's output
        frame, else the trigger's frame (known from its first message: see ``_step``)."""
        from .outputs import EstimateOutputs
        return EstimateOutputs(self.pubs['phase'], self.pubs['predicted_state'],
                               self.pubs['phase/change'], lm.phase_names, lm.spec.state_names,
                               frame, self.p['publish_covariance'])

    def _follow_trigger_frame(self) -> None:
        """At an episode start: outputs in the trigger messages' frame when the spec names
        no output frame."""
        frame = self.asm.trigger_frame
        if frame and self.lm.spec.output_frame is None and frame != self.out.frame_id:
            self.out = self.estimator.outputs = self._outputs(self.lm, frame)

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
                self.estimator.restart(self._last_error)
                if self.counters['internal_errors'] == 1:
                    self.get_logger().error(self._last_error)
        return cb

    # -- per step ------------------------------------------------------------------------
    def _step(self, step, t0):
        """One assembled step through the filter to the outputs (a hook subclasses extend)."""
        if step.new_episode:
            self._follow_trigger_frame()
            # once per episode, never per step (the logger's level check is not free)
            self.get_logger().debug(f'episode starts at stamp {step.stamp_ns} ns'
                                    f'{" (first step)" if self.steps == 0 else ""}')
        if self.estimator.step(step):
            self.lat_us.append((time.perf_counter_ns() - t0) / 1e3)

    # -- services / parameters -----------------------------------------------------------
    def _on_reset(self, request, response):
        if self.asm is None:
            response.success = False
            response.message = 'no model loaded (configure the node first)'
            return response
        self.asm.reset()
        self.estimator.reset()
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
            # the node goes on with the old model: a refused request, not a node failure
            self.get_logger().warning(f'parameter change refused: {exc}')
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
        if self.out is None:        # not running (or still waiting for subscribers)
            if self._wait is not None:
                end_wait(self, now)
            return
        if self.activity != self._idle[0]:      # inputs flow: _flush_idle has nothing to do
            self._idle = (self.activity, now)
        else:
            self._flush_idle(now)
        if self._graph_checks < len(GRAPH_CHECKS) or now >= self._next_diag:
            self._check_graph(now)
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
        """The /diagnostics message of the period ending at ``now`` (monotonic s)."""
        clock = self.get_clock().now()
        if clock.nanoseconds < self._last_clock_ns:     # /clock went back (bag loop, reset)
            self.counters['node_clock_jumps_back'] += 1
        self._last_clock_ns = clock.nanoseconds
        view = NodeView(f'{self.get_fully_qualified_name()}: phase estimation',
                        self.p['hardware_id'], clock.nanoseconds,
                        bool(self.get_parameter('use_sim_time').value), self._duplicate,
                        self._last_error, self.counters, self.lm.info)
        st = estimator_status(self.estimator, self.asm, self.dstate, now, period, view,
                              self.lat_us)
        return diagnostic_array([st], clock.to_msg())

    # -- the graph -----------------------------------------------------------------------
    def _check_graph(self, now):
        """Another node with this node's name and namespace: an ERROR line (once per
        change) and an ERROR status while it lasts.  Checked soon after start-up, while
        discovery completes, then every GRAPH_EVERY s."""
        due = GRAPH_CHECKS[self._graph_checks] if self._graph_checks < len(GRAPH_CHECKS) \
            else GRAPH_CHECKS[-1] + GRAPH_EVERY * (self._graph_checks - len(GRAPH_CHECKS) + 1)
        if now - self._started < due:
            return
        self._graph_checks += 1
        names = self.get_node_names_and_namespaces()
        pubs = []
        if self.pubs is not None and sum(1 for n, ns in names if n == self.get_name()
                                         and ns == self.get_namespace()) > 1:
            pubs = [(i.node_name, i.node_namespace, _gid(i.endpoint_gid))
                    for i in self.get_publishers_info_by_topic(self.pubs['phase'].topic_name)]
        problem = duplicate_problem(names, self.get_name(), self.get_namespace(), pubs)
        if problem and problem != self._duplicate:
            self.get_logger().error(problem)
        self._duplicate = problem


def _gid(gid) -> str:
    """The first bytes of an endpoint gid in hex: enough to tell two publishers apart."""
    return bytes(gid[:8]).hex() if gid is not None else '?'
