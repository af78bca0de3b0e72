"""Messages -> model steps ``(s_t, a_t)``; bags -> trajectories.  No rclpy.

ONE piece of code serves the trainer (bags read with ``rosbags``) and the estimator node (live
rclpy messages): both message kinds have the same attribute names, so everything here is
duck-typed (``msg.header.stamp.sec``, ``msg.name``, ``msg.position``, ``msg.pose.orientation``...).

Stepping rules (``TaskSpec.step``):

* ``trigger: <topic>`` - one step per message on the trigger topic, at its header stamp ``t``.
  Every other topic contributes its message whose header stamp is closest to ``t`` within
  ``tolerance``.  The choice is final once that topic has a message stamped ``>= t`` (later
  messages can only be farther away) or stamped beyond ``t + tolerance``; until then the step
  waits (at most ``max_pending`` steps wait; :meth:`Assembler.flush` resolves the rest).
  Steps come out in stamp order.
* ``period: <s>`` - one step per grid time ``k * period`` (absolute multiples of the period),
  the same closest-within-tolerance rule for every topic.
* A gap of more than ``episode_gap`` between consecutive steps (trigger stamps / message
  stamps) starts a new episode.  A step that cannot be built (a needed topic had no valid
  message within tolerance, or the trigger message itself was malformed) is dropped and counted,
  and the next step starts a new *segment* (``Step.new_episode`` is True): a transition is never
  built across a missing step.  Offline that splits the trajectory; online the filter resets.
* A backward stamp jump of more than ``episode_gap`` (e.g. a bag replayed again under
  ``use_sim_time``) resets the assembler instead of counting every later message as out of order.

Malformed messages are counted by reason in :attr:`Assembler.skipped` and skipped, never raised:
``missing_joint``, ``wrong_size`` (``len(position) != len(name)`` etc.), ``non_finite`` (NaN/inf
in a value that is used), ``out_of_order`` (stamp not after the topic's previous stamp),
``zero_stamp`` (header stamp 0: the publisher did not stamp), ``bad_quaternion`` (zero norm),
``bad_message`` (attributes missing: wrong type).

Angles (``roll``/``pitch``/``yaw`` of a pose) with ``unwrap: true`` are unwrapped within a
segment (each value is taken within pi of the previous one); the first value of a segment is in
(-pi, pi].

Labels (``labels:`` of the spec, ground truth from the simulator): the i-th label message of an
episode labels transition i of that episode.  A label belongs to the latest episode whose first
step was logged at or before the label's log time.
"""
from __future__ import annotations

import array
import bisect
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .taskspec import JOINT_STATE, TaskSpec, load_task_spec

__all__ = [
    'Assembler', 'BagResult', 'Episode', 'MESSAGE_REASONS', 'Step', 'assemble_messages',
    'load_bag', 'trajectories_from_bag', 'trajectories_from_bags', 'stamp_of',
]

MESSAGE_REASONS = ('missing_joint', 'wrong_size', 'non_finite', 'out_of_order', 'zero_stamp',
                   'bad_quaternion', 'bad_message')
TWO_PI = 2.0 * math.pi


@dataclass
class Step:
    """One model step: state ``s_k`` and action ``a_k`` at stamp ``t_k``."""

    stamp_ns: int
    state: np.ndarray          # (n,)
    action: np.ndarray         # (m,)
    new_episode: bool          # True: first step of an episode / segment (reset the filter)
    episode: int = 0           # episode counter (episodes split by `episode_gap`)
    index: int = 0             # index of the step's trigger within its episode


@dataclass
class Episode:
    """A trajectory with T transitions (architecture conventions)."""

    states: np.ndarray               # (T+1, n)
    actions: np.ndarray              # (T, m)
    labels: np.ndarray | None        # (T,) int, or None
    stamps: np.ndarray               # (T+1,) int64 ns, the step stamps
    source: str = ''                 # 'bag#episode[.segment]'

    @property
    def T(self) -> int:
        return int(self.actions.shape[0])

    def __len__(self) -> int:
        return self.T


class _Skip(Exception):
    def __init__(self, reason: str, detail: str = ''):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


def stamp_of(msg: Any) -> int | None:
    """Header stamp in ns, or None for a message without a header."""
    header = getattr(msg, 'header', None)
    if header is None:
        return None
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def _quat(msg):
    q = msg.pose.orientation
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n):
        raise _Skip('non_finite')
    if n < 1e-9:
        raise _Skip('bad_quaternion')
    return x / n, y / n, z / n, w / n


def _roll(msg):
    x, y, z, w = _quat(msg)
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def _pitch(msg):
    x, y, z, w = _quat(msg)
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))


def _yaw(msg):
    x, y, z, w = _quat(msg)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _pose_getter(fld: str):
    if fld == 'yaw':
        return _yaw
    if fld == 'roll':
        return _roll
    if fld == 'pitch':
        return _pitch
    part, comp = fld.split('.')
    if part == 'position':
        return lambda msg: float(getattr(msg.pose.position, comp))
    return lambda msg: float(getattr(msg.pose.orientation, comp))


class _TopicReader:
    """Validates one topic's messages and extracts the values of its channels."""

    def __init__(self, topic: str, msgtype: str, channels, projections):
        self.topic = topic
        self.msgtype = msgtype
        self.channels = channels            # list of Channel
        self.n = len(channels)
        self.fields = sorted({c.field for c in channels})
        self.projections = projections
        self._plans: dict[tuple, Any] = {}
        self.missing_joints: set[str] = set()
        if msgtype != JOINT_STATE:
            self._getters = [_pose_getter(c.field) for c in channels]

    def _plan(self, names: tuple):
        plan = self._plans.get(names)
        if plan is None:
            index = {n: i for i, n in enumerate(names)}
            if len(index) != len(names):
                plan = _Skip('wrong_size', 'repeated joint names')
            else:
                plan = []
                for c in self.channels:
                    if c.joint is not None:
                        i = index.get(c.joint)
                        if i is None:
                            self.missing_joints.add(c.joint)
                            plan = _Skip('missing_joint', c.joint)
                            break
                        plan.append((c.field, i, None))
                    else:
                        weights = self.projections[c.projection]
                        missing = [j for j in weights if j not in index]
                        if missing:
                            self.missing_joints.update(missing)
                            plan = _Skip('missing_joint', missing[0])
                            break
                        idx = np.array([index[j] for j in weights], dtype=np.intp)
                        w = np.array(list(weights.values()), dtype=float)
                        plan.append((c.field, idx, w))
            if len(self._plans) > 16:
                self._plans.clear()
            self._plans[names] = plan
        if isinstance(plan, _Skip):
            raise plan
        return plan

    def values(self, msg) -> list:
        """The channel values of a message (floats, in channel order); raises _Skip(reason)."""
        try:
            if self.msgtype == JOINT_STATE:
                out = self._joint_values(msg)
            else:
                out = [g(msg) for g in self._getters]
        except (AttributeError, TypeError, ValueError) as exc:
            raise _Skip('bad_message', str(exc)) from None
        if not math.isfinite(sum(out)):          # NaN/inf propagate into the sum
            if not all(map(math.isfinite, out)):
                raise _Skip('non_finite')
        return out

    def _joint_values(self, msg) -> list:
        names = msg.name
        columns = {}
        for f in self.fields:
            col = getattr(msg, f)
            # rclpy: array.array('d') (indexed as it is); rosbags: ndarray; else a list
            if not (isinstance(col, array.array) and col.typecode == 'd'):
                col = np.asarray(col, dtype=float)
                if col.ndim != 1:
                    raise _Skip('wrong_size', f'{f}: {col.size} values for {len(names)} names')
            if len(col) != len(names):
                raise _Skip('wrong_size', f'{f}: {len(col)} values for {len(names)} names')
            columns[f] = col
        out = []
        for f, i, w in self._plan(tuple(names)):
            col = columns[f]
            if w is None:
                out.append(col[i])
            else:
                if not isinstance(col, np.ndarray):
                    col = np.frombuffer(col, dtype=np.float64)
                out.append(float(col[i] @ w))
        return out


class Assembler:
    """Turns a time-ordered stream of ``(topic, stamp_ns, msg)`` into :class:`Step` s.

    ``push(topic, stamp_ns, msg)`` returns the steps completed by this message (usually 0 or 1).
    ``stamp_ns`` is the receive / bag log time; the header stamp is used when the message has
    one (always, for the spec's input types).  Unknown topics are ignored.
    """

    def __init__(self, spec: TaskSpec | str | Path | dict, *, max_pending: int = 8,
                 buffer_len: int = 2048):
        spec = load_task_spec(spec)
        spec.require_complete()
        self.spec = spec
        self.trigger = spec.trigger
        self.period_ns = None if spec.period is None else int(round(spec.period * 1e9))
        self.tol_ns = int(round(spec.tolerance * 1e9))
        self.gap_ns = int(round(spec.episode_gap * 1e9))
        self.max_pending = max_pending
        self.buffer_len = buffer_len
        self.n_state, self.n_action = spec.n_state, spec.n_action
        chans = [*spec.state, *spec.action]
        self._readers: dict[str, _TopicReader] = {}
        for topic, msgtype in spec.topics.items():
            cs = [c for c in chans if c.topic == topic]
            self._readers[topic] = _TopicReader(topic, msgtype, cs, spec.projections)
        self._buffered = [t for t in spec.topics if t != self.trigger and self._readers[t].n]
        # A step's values come as the trigger's then each buffered topic's, in channel order;
        # `_order` puts them into [state, action] order (None: they are in it already).
        order = [i for t in [self.trigger, *self._buffered] if t is not None
                 for i, c in enumerate(chans) if c.topic == t]
        self._order = (None if order == list(range(len(chans)))
                       else np.argsort(np.array(order, dtype=np.intp)))
        self._unwrap = np.array([i for i, c in enumerate(spec.state) if c.unwrap], dtype=np.intp)
        self.skipped: Counter = Counter()             # message reason -> count
        self.skipped_by_topic: Counter = Counter()    # (topic, reason) -> count
        self.dropped_steps: Counter = Counter()       # step reason ('no_match:<topic>', ...) -> count
        self.received: Counter = Counter()            # topic -> valid messages
        self.steps_out = 0
        self.resets = 0
        self.last_detail: dict[str, str] = {}         # reason -> last detail text
        self.episode = -1
        self._full_reset()

    # -- state ---------------------------------------------------------------------------
    def _full_reset(self) -> None:
        self._buffers = {t: deque(maxlen=self.buffer_len) for t in self._buffered}
        self._last_stamp: dict[str, int] = {}
        self._pending: deque = deque()               # [stamp, trigger_values, episode, index, valid]
        self._last_step_stamp: int | None = None     # last trigger / grid time
        self._index = -1
        self._next_grid: int | None = None
        self._last_any: int | None = None
        self._break = True                           # next emitted step starts a segment
        self._prev_state: np.ndarray | None = None
        self._last_emitted_episode = None

    def reset(self) -> None:
        """Forget everything buffered; the next step starts a new episode."""
        self._full_reset()
        self.resets += 1

    def _count(self, topic: str, reason: str, detail: str = '') -> None:
        self.skipped[reason] += 1
        self.skipped_by_topic[(topic, reason)] += 1
        if detail:
            self.last_detail[reason] = f'{topic}: {detail}'

    # -- input ---------------------------------------------------------------------------
    def push(self, topic: str, stamp_ns: int, msg: Any) -> list[Step]:
        reader = self._readers.get(topic)
        if reader is None:
            return []
        try:
            st = stamp_of(msg)
        except (AttributeError, TypeError, ValueError):
            self._count(topic, 'bad_message', 'no header stamp')
            return []
        if st is None:
            st = int(stamp_ns)
        if st == 0:
            self._count(topic, 'zero_stamp')
            return []
        last = self._last_stamp.get(topic)
        if last is not None and st <= last:
            if last - st > self.gap_ns:       # time went back (bag replayed again): start over
                self._full_reset()
                self.resets += 1
            else:
                self._count(topic, 'out_of_order', f'{st} after {last}')
                return []
        self._last_stamp[topic] = st
        try:
            values = reader.values(msg) if reader.n else []
            valid = True
        except _Skip as skip:
            self._count(topic, skip.reason, skip.detail)
            values, valid = None, False
        if valid:
            self.received[topic] += 1
        out: list[Step] = []
        if self.period_ns is None:
            if topic == self.trigger:
                self._new_trigger(st, values, valid, out)
            elif valid and reader.n:
                self._buffers[topic].append((st, values))
        else:
            self._advance_grid(st, out)
            if valid and reader.n:
                self._buffers[topic].append((st, values))
        self._resolve(out, force=False)
        return out

    def flush(self) -> list[Step]:
        """Resolve all waiting steps with what has been received (end of a bag)."""
        out: list[Step] = []
        self._resolve(out, force=True, all_=True)
        return out

    def _start_slot(self, t: int, out: list) -> tuple[int, int]:
        if self._last_step_stamp is None or t - self._last_step_stamp > self.gap_ns:
            # new episode: resolve what still waits from the previous one first
            self._resolve(out, force=True, all_=True)
            self.episode += 1
            self._index = 0
            self._break = True
        else:
            self._index += 1
        self._last_step_stamp = t
        return self.episode, self._index

    def _new_trigger(self, t: int, values, valid: bool, out: list) -> None:
        ep, idx = self._start_slot(t, out)
        self._pending.append([t, values, ep, idx, valid])
        while len(self._pending) > self.max_pending:
            self._resolve(out, force=True, one=True)

    def _advance_grid(self, st: int, out: list) -> None:
        P = self.period_ns
        if self._last_any is None or st - self._last_any > self.gap_ns:
            self._next_grid = -(-st // P) * P
            self._last_step_stamp = None
        self._last_any = max(st, self._last_any or st)
        while self._next_grid <= st:
            t = self._next_grid
            ep, idx = self._start_slot(t, out)
            self._pending.append([t, None, ep, idx, True])
            self._next_grid += P
            while len(self._pending) > self.max_pending:
                self._resolve(out, force=True, one=True)

    # -- matching ------------------------------------------------------------------------
    def _match(self, topic: str, t: int, force: bool):
        """('ok', values) | ('wait', None) | ('missing', None) for the step at t."""
        buf = self._buffers[topic]
        tol = self.tol_ns
        best, best_d = None, None
        latest = None
        for s, v in buf:
            latest = s
            d = abs(s - t)
            if d <= tol and (best_d is None or d < best_d):
                best, best_d = v, d
        if latest is not None and latest >= t:
            return ('ok', best) if best is not None else ('missing', None)
        last_seen = self._last_stamp.get(topic)
        if last_seen is not None and last_seen > t + tol:
            return ('ok', best) if best is not None else ('missing', None)
        if force:
            return ('ok', best) if best is not None else ('missing', None)
        return ('wait', None)

    def _resolve(self, out: list, force: bool, one: bool = False, all_: bool = False) -> None:
        first = True
        while self._pending:
            t, tvals, ep, idx, valid = self._pending[0]
            do_force = force and (all_ or first)
            first = False
            values = list(tvals) if tvals else []
            reason = None
            if not valid:
                reason = f'bad_trigger:{self.trigger}'
            else:
                for topic in self._buffered:
                    status, v = self._match(topic, t, do_force)
                    if status == 'wait':
                        return
                    if status == 'missing':
                        reason = f'no_match:{topic}'
                        break
                    values += v
            self._pending.popleft()
            self._prune(t)
            if reason is not None:
                self.dropped_steps[reason] += 1
                self._break = True
            else:
                out.append(self._emit(t, values, ep, idx))
            if one:
                return

    def _prune(self, t: int) -> None:
        lim = t - self.tol_ns
        for buf in self._buffers.values():
            # keep the newest entry even if old: it may still be the latest seen
            while len(buf) > 1 and buf[0][0] < lim:
                buf.popleft()

    def _emit(self, t, values, ep, idx) -> Step:
        vec = np.array(values, dtype=float)
        if self._order is not None:
            vec = vec[self._order]
        state = vec[:self.n_state]                # views of a fresh array: not shared
        action = vec[self.n_state:]
        new = self._break or self._last_emitted_episode != ep
        if self._unwrap.size:
            if not new and self._prev_state is not None:
                u = self._unwrap
                prev = self._prev_state[u]
                state[u] = state[u] + TWO_PI * np.round((prev - state[u]) / TWO_PI)
            self._prev_state = state.copy()
        self._break = False
        self._last_emitted_episode = ep
        self.steps_out += 1
        return Step(t, state, action, new, ep, idx)

    # -- reporting -----------------------------------------------------------------------
    def stats(self) -> dict:
        return {
            'steps': self.steps_out,
            'skipped_messages': dict(self.skipped),
            'skipped_by_topic': {f'{t}:{r}': n for (t, r), n in self.skipped_by_topic.items()},
            'dropped_steps': dict(self.dropped_steps),
            'received': dict(self.received),
            'resets': self.resets,
        }

    def hints(self) -> list[str]:
        """Likely misconfigurations, in words (for diagnostics and error messages)."""
        hints = []
        for topic in self.spec.topics:
            bad = sum(n for (t, _), n in self.skipped_by_topic.items() if t == topic)
            if self.received[topic] == 0 and bad == 0:
                hints.append(f'no message on {topic} yet')
            elif self.received[topic] == 0:
                reasons = sorted(r for (t, r) in self.skipped_by_topic if t == topic)
                hints.append(f'every message on {topic} was rejected ({", ".join(reasons)})')
            reader = self._readers[topic]
            if reader.missing_joints:
                hints.append(f'{topic} lacks joint(s) {", ".join(sorted(reader.missing_joints)[:5])}')
            if self.skipped_by_topic[(topic, 'zero_stamp')]:
                hints.append(f'{topic} has zero header stamps (the publisher does not stamp)')
        for reason, n in self.dropped_steps.most_common(3):
            if reason.startswith('no_match:'):
                hints.append(f'{n} steps had no {reason[9:]} message within '
                             f'{self.spec.tolerance} s (stamps from different clocks? '
                             f'tolerance too small?)')
        return hints


# --------------------------------------------------------------------------------------
# offline: streams and bags -> episodes

@dataclass
class BagResult:
    episodes: list[Episode]
    stats: dict = field(default_factory=dict)
    hints: list[str] = field(default_factory=list)
    topics: dict = field(default_factory=dict)     # what the bag contains


def assemble_messages(messages: Iterable[tuple[str, int, Any]], spec, *, source: str = '',
                      min_transitions: int = 1) -> tuple[list[Episode], Assembler]:
    """Episodes from a log-time ordered stream of ``(topic, log_time_ns, msg)``."""
    spec = load_task_spec(spec)
    asm = Assembler(spec)
    label_topic = spec.labels.topic if spec.labels else None
    labels: list[tuple[int, int]] = []         # (log time, value)
    episode_start: list[tuple[int, int]] = []  # (log time of the episode's first step, episode)
    segments: list[list[Step]] = []

    def take(steps):
        for s in steps:
            if s.new_episode or not segments:
                segments.append([])
            segments[-1].append(s)

    for topic, log_ns, msg in messages:
        if topic == label_topic:
            try:
                labels.append((int(log_ns), int(msg.data)))
            except (AttributeError, TypeError, ValueError):
                asm._count(topic, 'bad_message', 'label without integer data')
            continue
        before = asm.episode
        take(asm.push(topic, log_ns, msg))
        if asm.episode != before:
            episode_start.append((int(log_ns), asm.episode))
    take(asm.flush())

    per_episode: dict[int, list[int]] = {}
    starts = [s for s, _ in episode_start]
    for log_ns, value in labels:
        i = bisect.bisect_right(starts, log_ns) - 1
        if i < 0:
            asm.dropped_steps['label_before_first_step'] += 1
            continue
        per_episode.setdefault(episode_start[i][1], []).append(value)

    episodes = []
    seg_no: Counter = Counter()
    for seg in segments:
        if len(seg) < min_transitions + 1:
            asm.dropped_steps['short_segment'] += 1
            continue
        T = len(seg) - 1
        ep = seg[0].episode
        seg_no[ep] += 1
        lab = None
        if label_topic is not None and ep in per_episode:
            j = seg[0].index
            vals = per_episode[ep]
            if len(vals) >= j + T:
                lab = np.asarray(vals[j:j + T], dtype=int)
            else:
                asm.dropped_steps['labels_incomplete'] += 1
        name = f'{source}#{ep}' + (f'.{seg_no[ep] - 1}' if seg_no[ep] > 1 else '')
        episodes.append(Episode(
            states=np.stack([s.state for s in seg]),
            actions=np.stack([s.action for s in seg[:-1]]),
            labels=lab,
            stamps=np.array([s.stamp_ns for s in seg], dtype=np.int64),
            source=name))
    return episodes, asm


def load_bag(path: str | Path, spec, *, min_transitions: int = 1,
             allow_partial: bool = False) -> BagResult:
    """Episodes of one bag (sqlite3 or mcap, split or not) plus what was skipped and why."""
    from . import bagio
    spec = load_task_spec(spec)
    path = Path(path)
    if not path.exists():
        raise bagio.BagError(f'{path}: no such bag')
    bag = bagio.open_bag(path, allow_partial=allow_partial)   # opened once, read once
    available = bagio.bag_topics(bag)
    by_name = {t.lstrip('/'): (mt, n) for t, (mt, n) in available.items()}
    problems = []
    for topic, msgtype in spec.topics.items():
        if topic not in by_name:
            problems.append(f'missing topic {topic} [{msgtype}]')
        elif by_name[topic][0] != msgtype:
            problems.append(f'topic {topic} has type {by_name[topic][0]}, expected {msgtype}')
        elif by_name[topic][1] == 0:
            problems.append(f'topic {topic} has no messages')
    if problems:
        raise bagio.BagError(f'{path}: {"; ".join(problems)}; the bag contains '
                             f'{bagio.describe_topics(available)}')
    wanted = list(spec.topics)
    if spec.labels is not None and spec.labels.topic in by_name:
        if by_name[spec.labels.topic][0] != spec.labels.type:
            raise bagio.BagError(f'{path}: label topic {spec.labels.topic} has type '
                                 f'{by_name[spec.labels.topic][0]}, expected {spec.labels.type}; '
                                 f'the bag contains {bagio.describe_topics(available)}')
        wanted.append(spec.labels.topic)
    stream = ((m.topic, m.log_time_ns, m.msg) for m in bagio.read_messages(bag, topics=wanted))
    episodes, asm = assemble_messages(stream, spec, source=str(path),
                                      min_transitions=min_transitions)
    result = BagResult(episodes, asm.stats(), asm.hints(), available)
    if not episodes:
        st = result.stats
        raise bagio.BagError(
            f'{path}: no trajectory with at least {min_transitions} transition(s) '
            f'({st["steps"]} steps built; dropped steps {st["dropped_steps"] or "none"}; '
            f'skipped messages {st["skipped_by_topic"] or "none"}'
            + (f'; {"; ".join(result.hints)}' if result.hints else '')
            + f'); the bag contains {bagio.describe_topics(available)}')
    return result


def trajectories_from_bag(path: str | Path, spec, **kw) -> list[Episode]:
    """Episodes of one bag (one bag may hold several episodes, split by the episode gap)."""
    return load_bag(path, spec, **kw).episodes


def trajectories_from_bags(paths: Sequence[str | Path], spec, **kw) -> list[Episode]:
    """Episodes of several bags (each bag's episodes are separate trajectories)."""
    spec = load_task_spec(spec)
    out: list[Episode] = []
    for p in paths:
        out.extend(trajectories_from_bag(p, spec, **kw))
    return out
