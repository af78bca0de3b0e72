"""Task specs (``config/<task>.yaml``): which message fields become the model's state and action.

``load_task_spec(path_or_dict)`` reads the YAML with ``yaml.safe_load``, validates every key
and returns a frozen :class:`TaskSpec`.  Errors are :class:`TaskSpecError` naming the file and
the key (``config/push.yaml: state[2].topic: ...``).  No rclpy here: the trainer, the demo and
the tests use it on machines without ROS.

The format is documented in the comments of ``config/push.yaml`` and in ``README.md``.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = ['TaskSpec', 'load_task_spec', 'resolve_spec_path']

from .channels import Channel, feature_spec_of, read_channels, read_features
from .checks import (LabelSpec, TaskSpecError, read_labels, read_model, read_projections,
                     read_step, read_topics, spec_error)

TOP_KEYS = ('task', 'version', 'step', 'topics', 'projections', 'state', 'action',
            'features', 'labels', 'model', 'control')   # control: read by star_ros.control


@dataclass(frozen=True)
class TaskSpec:
    task: str
    version: int
    trigger: str | None            # step per message on this topic, or
    period: float | None           # step per `period` seconds (exactly one is set)
    tolerance: float               # s
    episode_gap: float             # s
    topics: dict[str, str]         # relative topic name -> msgtype
    arrival_topics: frozenset      # topics stamped by their receive / log time (`stamp: arrival`)
    state: tuple[Channel, ...]
    action: tuple[Channel, ...]
    features: list                 # terms for FeatureSpec.from_terms
    projections: dict[str, dict[str, float]]
    labels: LabelSpec | None
    model: dict[str, Any]
    source: str = '<dict>'
    raw: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def state_names(self) -> list[str]:
        return [c.name for c in self.state]

    @property
    def action_names(self) -> list[str]:
        return [c.name for c in self.action]

    @property
    def n_state(self) -> int:
        return len(self.state)

    @property
    def n_action(self) -> int:
        return len(self.action)

    @property
    def setpoint_actions(self) -> bool:
        """True if an action is a set-point difference: step t is known only at step t+1."""
        return any(c.setpoint for c in self.action)

    @property
    def phase_names(self) -> list[str] | None:
        names = self.model.get('phase_names')
        return list(names) if names else None

    def all_topics(self) -> dict[str, str]:
        """Topics of the spec including the label topic (what the recorder records)."""
        out = dict(self.topics)
        if self.labels is not None:
            out[self.labels.topic] = self.labels.type
        return out

    def empty_projections(self) -> list[str]:
        """Projections used by a channel but without weights (to be filled in before use)."""
        used = {c.projection for c in (*self.state, *self.action) if c.projection}
        return sorted(p for p in used if not self.projections.get(p))

    def require_complete(self) -> None:
        """Raise if a used projection has no weights (e.g. mill.yaml's eigengrasp: ``{}``)."""
        empty = self.empty_projections()
        if empty:
            raise TaskSpecError(
                f'{self.source}: projections.{empty[0]}: no weights; fill them in '
                f'(star_ros.sim provides the eigengrasp) or use '
                f'TaskSpec.with_projections({{{empty[0]!r}: {{joint: weight}}}})')

    def with_projections(self, projections: Mapping[str, Mapping[str, float]]) -> 'TaskSpec':
        """A copy with the given projection weights set (validated like the file's)."""
        raw = copy.deepcopy(self.raw)
        raw.setdefault('projections', {})
        for name, weights in projections.items():
            raw['projections'][name] = {str(k): float(v) for k, v in dict(weights).items()}
        return load_task_spec(raw, source=self.source)

    def to_dict(self) -> dict:
        """A plain (JSON/YAML-serializable) dict that ``load_task_spec`` turns back into this spec."""
        return copy.deepcopy(self.raw)

    def feature_spec(self):
        """``FeatureSpec.from_terms(features, state_names)`` of the model package."""
        return feature_spec_of(self.source, self.features, self.state_names)


def resolve_spec_path(spec: 'str | Path') -> Path:
    """A task spec path as given, or a shipped one by name (``push`` -> ``config/push.yaml``).

    Shipped specs are looked up in the package's installed share directory (colcon / pip)
    and next to the sources; a path that exists always wins.
    """
    path = Path(spec)
    if path.exists() or path.parent != Path('.') or not str(spec):
        return path
    name = path.name if path.suffix in ('.yaml', '.yml') else f'{path.name}.yaml'
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('star_ros')) / 'config' / name)
    except Exception:  # not installed through the ament index
        pass
    candidates.append(Path(__file__).resolve().parents[2] / 'config' / name)
    for c in candidates:
        if c.exists():
            return c
    return path


def load_task_spec(spec: 'str | Path | Mapping | TaskSpec', *, source: str | None = None) -> TaskSpec:
    """Load and validate a task spec from a YAML file, a dict (e.g. model metadata) or a TaskSpec."""
    if isinstance(spec, TaskSpec):
        return spec
    if isinstance(spec, (str, Path)):
        path = resolve_spec_path(spec)
        src = source or str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise TaskSpecError(f'{src}: cannot read task spec ({exc.strerror or exc})') from exc
        import yaml
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise TaskSpecError(f'{src}: not valid YAML ({str(exc).splitlines()[0]})') from exc
    elif isinstance(spec, Mapping):
        src = source or '<dict>'
        data = copy.deepcopy(dict(spec))
    else:
        raise TaskSpecError(f'{source or "<task spec>"}: expected a path or a dict, not '
                            f'{type(spec).__name__}')
    if not isinstance(data, dict):
        raise TaskSpecError(f'{src}: the task spec must be a YAML mapping, not {type(data).__name__}')
    return _validate(data, src)


def _validate(data: dict, src: str) -> TaskSpec:
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise spec_error(src, str(unknown[0]), f'unknown key (known: {", ".join(TOP_KEYS)})')
    for key in ('task', 'step', 'topics', 'state', 'action', 'features'):
        if key not in data:
            raise spec_error(src, key, 'missing (required)')
    task = data['task']
    if not isinstance(task, str) or not task:
        raise spec_error(src, 'task', f'must be a non-empty string, not {task!r}')
    version = data.get('version', 1)
    if version != 1:
        raise spec_error(src, 'version', f'unsupported version {version!r} (this star_ros reads 1)')
    topics, arrival = read_topics(src, data)
    trigger, period, tolerance, episode_gap = read_step(src, data, topics)
    projections = read_projections(src, data)
    names_seen: dict[str, str] = {}
    state = read_channels(src, data, 'state', topics, projections, names_seen)
    action = read_channels(src, data, 'action', topics, projections, names_seen)
    state_names = [c.name for c in state]
    features = read_features(src, data, state_names)
    return TaskSpec(task=task, version=int(version), trigger=trigger, period=period,
                    tolerance=tolerance, episode_gap=episode_gap, topics=topics,
                    arrival_topics=frozenset(arrival), state=state,
                    action=action, features=copy.deepcopy(features), projections=projections,
                    labels=read_labels(src, data, topics), model=read_model(src, data), source=src,
                    raw=data)

