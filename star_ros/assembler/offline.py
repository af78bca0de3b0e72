"""Offline: streams of ``(topic, log_time, msg)`` and rosbag2 bags -> :class:`Episode` s.

Labels (``labels:`` of the spec, ground truth from the simulator): the i-th label message of an
episode labels transition i of that episode.  A label belongs to the latest episode whose first
step was logged at or before the label's log time.
"""
from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..taskspec import load_task_spec
from .core import Assembler, Step

__all__ = ['BagResult', 'Episode', 'assemble_messages', 'load_bag', 'trajectories_from_bag',
           'trajectories_from_bags']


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
    segments, labels, episode_start = _segments(asm, messages, label_topic)
    per_episode = _labels_per_episode(asm, labels, episode_start)
    return _episodes(asm, segments, per_episode, label_topic, source, min_transitions), asm


def _segments(asm: Assembler, messages, label_topic):
    """The stream through ``asm``: (segments of steps, labels as (log time, value), the
    (log time of its first step, episode) of each episode)."""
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
    return segments, labels, episode_start


def _labels_per_episode(asm: Assembler, labels, episode_start) -> dict[int, list[int]]:
    """Label values by episode: a label belongs to the latest episode that began before it."""
    per_episode: dict[int, list[int]] = {}
    starts = [s for s, _ in episode_start]
    for log_ns, value in labels:
        i = bisect.bisect_right(starts, log_ns) - 1
        if i < 0:
            asm.dropped_steps['label_before_first_step'] += 1
            continue
        per_episode.setdefault(episode_start[i][1], []).append(value)
    return per_episode


def _episodes(asm: Assembler, segments, per_episode, label_topic, source: str,
              min_transitions: int) -> list[Episode]:
    """The segments long enough as :class:`Episode` s, with their labels if complete."""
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
    return episodes


def load_bag(path: str | Path, spec, *, min_transitions: int = 1,
             allow_partial: bool = False) -> BagResult:
    """Episodes of one bag (sqlite3 or mcap, split or not) plus what was skipped and why."""
    from .. import bags as bagstore
    spec = load_task_spec(spec)
    path = Path(path)
    if not path.exists():
        raise bagstore.BagError(f'{path}: no such bag')
    bag = bagstore.open_bag(path, allow_partial=allow_partial)   # opened once, read once
    available = bagstore.bag_topics(bag)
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
        raise bagstore.BagError(f'{path}: {"; ".join(problems)}; the bag contains '
                             f'{bagstore.describe_topics(available)}')
    wanted = list(spec.topics)
    if spec.labels is not None and spec.labels.topic in by_name:
        if by_name[spec.labels.topic][0] != spec.labels.type:
            raise bagstore.BagError(f'{path}: label topic {spec.labels.topic} has type '
                                 f'{by_name[spec.labels.topic][0]}, expected {spec.labels.type}; '
                                 f'the bag contains {bagstore.describe_topics(available)}')
        wanted.append(spec.labels.topic)
    stream = ((m.topic, m.log_time_ns, m.msg) for m in bagstore.read_messages(bag, topics=wanted))
    episodes, asm = assemble_messages(stream, spec, source=str(path),
                                      min_transitions=min_transitions)
    result = BagResult(episodes, asm.stats(), asm.hints(), available)
    if not episodes:
        st = result.stats
        raise bagstore.BagError(
            f'{path}: no trajectory with at least {min_transitions} transition(s) '
            f'({st["steps"]} steps built; dropped steps {st["dropped_steps"] or "none"}; '
            f'skipped messages {st["skipped_by_topic"] or "none"}'
            + (f'; {"; ".join(result.hints)}' if result.hints else '')
            + f'); the bag contains {bagstore.describe_topics(available)}')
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
