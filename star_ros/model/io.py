"""Model files: an ``.npz`` of the parameter arrays plus one JSON metadata document.

Format version 3 (written for models with nonlinear features) is version 2 whose
``feature_spec`` may hold nonlinear terms (``abs``, ``norm``, ``project``): the feature arrays
are then the linear pre-map (``feature_matrix`` (n, p), ``feature_offset`` (p,), p >= d) and
the operations on it come from the spec (``features.py``).  Models with linear features only
are still written as version 2, so older readers load them; a reader of versions 1-2 refuses
a version-3 file by its version instead of computing wrong features.

Format version 2 (written for linear features): every component's arrays under ``<component>.<name>``
(``dynamics.A``, ``features.feature_matrix``, ``transitions.W``, ``initial.W0``, ...) and
``__metadata__``, a 0-d unicode array with the JSON document::

    {"format": "star_ros.model", "format_version": 2, "n_phases": K, "n_state": n,
     "n_action": m, "n_features": d,
     "components": {"transitions": "star"|"arhmm"|"recurrent", "initial": "softmax"|"vector",
                    "dynamics": {"mode": "full"|"b_only", "offset": bool,
                                 "groups": [{name, states, across_phases, dynamics}] | null}},
     "feature_spec": {"terms": [...], "state_names": [...]},
     "state_names": [...], "action_names": [...], "phase_names": [...],
     "hyperparameters": {...}, "training_summary": {...}, "arrays": {key: {"shape", "sha256"}},
     "metadata": {... user dict, e.g. "task_spec" ...}}

``dynamics.groups`` (the model's ``dynamics_groups``, states by name) and
``hyperparameters.sticky`` were added within version 2: files without them load as models
without groups and without the sticky prior, and readers that ignore them still get the same
filter, smoother and forecasts (the groups only shape the arrays' structure).

Version 1 (read): flat array names (``A``, ``W``, ``P``, ...) and ``"transitions"``,
``"dynamics"``, ``"offset"`` at the top level.  Loading uses ``np.load(allow_pickle=False)``;
any other version, a missing or mis-shaped array, a checksum mismatch or a truncated/corrupt
file raises :class:`ModelFileError` naming the file and the reason.  Saving is atomic
(temporary file + rename) and the file gets the mode the umask gives (like any file the
user writes), not the private mode of the temporary file.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from .features import FeatureSpec, FeatureSpecError
from .components import DYNAMICS_ARRAYS, initial_class, transitions_class
from .params import StarParams

__all__ = ['FORMAT_NAME', 'FORMAT_VERSION', 'READABLE_VERSIONS', 'NONLINEAR_FEATURES_VERSION', 'ModelFileError', 'save_model', 'load_model',
           'read_metadata']

FORMAT_NAME = 'star_ros.model'
FORMAT_VERSION = 3               # the newest; linear-feature models are written as 2
READABLE_VERSIONS = (1, 2, 3)
#: the version that introduced nonlinear feature terms
NONLINEAR_FEATURES_VERSION = 3
_META_KEY = '__metadata__'
#: StarModel options stored under "hyperparameters" and passed back to it on loading
_HYPERPARAMETERS = ('n_restarts', 'max_iter', 'tol', 'ridge', 'cov_floor', 'transition_l2',
                    'pseudocount', 'min_phase_weight', 'init', 'sticky')


class ModelFileError(Exception):
    """A model file could not be written or read; ``path`` and ``reason`` say why."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f'{path}: {reason}')


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _jsonable(x: Any):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


_FEATURE_ARRAYS = ('feature_matrix', 'feature_offset', 'feature_mean', 'feature_scale')


def _groups(kind: str) -> dict:
    """Array name -> component group of a ``kind`` model (the version-2 key prefix)."""
    trans = transitions_class(kind)
    out = {k: 'dynamics' for k in DYNAMICS_ARRAYS}
    out.update({k: 'features' for k in _FEATURE_ARRAYS})
    out.update({k: 'transitions' for k in trans.shapes(2, 1)})
    out.update({k: 'initial' for k in initial_class(trans.initial).shapes(2, 1)})
    return out


def _umask() -> int:
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('Umask:'):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)          # no /proc: read it the portable way (not thread-safe)
    os.umask(mask)
    return mask


def save_model(path, model, metadata: Optional[Mapping] = None) -> Path:
    """Write a fitted StarModel; ``metadata`` (JSON-serializable dict) comes back as
    ``load_model(path).metadata_``."""
    path = Path(path)
    p: StarParams = model.check_fitted()
    groups = _groups(p.kind)
    arrays = {f'{groups[k]}.{k}': np.ascontiguousarray(v, dtype=np.float64)
              for k, v in p.arrays().items()}
    user = dict(getattr(model, 'metadata_', {}) or {})
    if metadata:
        user.update(metadata)
    options = model.get_params()
    hyper = {k: options[k] for k in _HYPERPARAMETERS}
    doc = {
        'format': FORMAT_NAME,
        'format_version': 2 if p.feature_ops is None else NONLINEAR_FEATURES_VERSION,
        'n_phases': p.n_phases, 'n_state': p.n_state, 'n_action': p.n_action,
        'n_features': p.n_features,
        'components': {'transitions': p.kind, 'initial': p.initial.name,
                       'dynamics': {'mode': model.dynamics, 'offset': bool(model.offset_),
                                    'groups': _groups_doc(model, p.n_state)}},
        'feature_spec': model.feature_spec_.to_dict(),
        'state_names': list(model.state_names), 'action_names': list(model.action_names),
        'phase_names': list(model.phase_names), 'hyperparameters': hyper,
        'training_summary': getattr(model, 'training_summary_', {}) or {},
        'arrays': {k: {'shape': list(v.shape), 'sha256': _sha(v)} for k, v in arrays.items()},
        'metadata': user,
    }
    try:
        text = json.dumps(_jsonable(doc), indent=1, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(path, f'metadata is not JSON-serializable ({exc})') from None
    arrays[_META_KEY] = np.array(text)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=str(path.parent))
    try:
        with os.fdopen(fd, 'wb') as f:
            np.savez(f, **arrays)
        os.chmod(tmp, 0o666 & ~_umask())     # mkstemp's 0600 would hide it from other users
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise ModelFileError(path, f'cannot write ({exc})') from None
    return path


def _groups_doc(model, n: int):
    """The model's dynamics groups as saved (states by name), or None."""
    groups = model.dynamics_groups_for(n)
    if groups is None:
        return None
    names = list(model.state_names) if model.state_names else None
    return [g.to_dict(names) for g in groups]


def _read(path: Path):
    if not path.exists():
        raise ModelFileError(path, 'no such file')
    try:
        with open(path, 'rb') as f:
            magic = f.read(4)
    except OSError as exc:
        raise ModelFileError(path, f'cannot read ({exc})') from None
    if magic != b'PK\x03\x04':
        # np.load would take any other content for a pickle and suggest loading it unsafely
        raise ModelFileError(path, 'not a star_ros model file (not an .npz archive)')
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            if _META_KEY not in names:
                raise ModelFileError(path, f'not a star_ros model file (no {_META_KEY} entry)')
            text = str(z[_META_KEY][()])
            arrays = {k: z[k] for k in names if k != _META_KEY}
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(path, f'truncated or corrupt file ({exc})') from None
    except ValueError as exc:
        raise ModelFileError(path, f'corrupt or unsupported content ({exc})') from None
    except OSError as exc:
        raise ModelFileError(path, f'cannot read ({exc})') from None
    except Exception as exc:   # zlib.error, KeyError inside a damaged archive, ...
        raise ModelFileError(path, f'corrupt file ({type(exc).__name__}: {exc})') from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(path, f'metadata is not valid JSON ({exc})') from None
    if not isinstance(doc, dict):
        raise ModelFileError(path, 'metadata is not a JSON object')
    return doc, arrays


def read_metadata(path) -> dict:
    """The JSON metadata document of a model file (validated format and version; a version-1
    document is returned in the version-2 layout)."""
    path = Path(path)
    doc, arrays = _read(path)
    return _upgrade(path, doc, arrays)[0]


def _check_version(path, doc) -> None:
    if doc.get('format') != FORMAT_NAME:
        raise ModelFileError(path, f"format is {doc.get('format')!r}, expected {FORMAT_NAME!r}")
    if doc.get('format_version') not in READABLE_VERSIONS:
        raise ModelFileError(path, f"format version {doc.get('format_version')!r} is not supported "
                                   f'(this star_ros reads versions '
                                   f'{", ".join(map(str, READABLE_VERSIONS))})')


def _upgrade(path, doc, arrays):
    """(doc, arrays by plain name) in the version-2 layout, from a version-1, -2 or -3 file
    (version 3 is version 2's layout)."""
    _check_version(path, doc)
    manifest = doc.get('arrays') or {}
    if doc['format_version'] == 1:
        try:
            doc = dict(doc, components={
                'transitions': doc['transitions'],
                'dynamics': {'mode': doc['dynamics'],
                             'offset': bool(doc.get('offset', doc['dynamics'] == 'full'))}})
        except KeyError as exc:
            raise ModelFileError(path, f'metadata lacks the field {exc}') from None
        return doc, arrays, {k: v for k, v in manifest.items()}
    plain, plain_manifest = {}, {}
    try:
        groups = _groups(doc['components']['transitions'])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(path, f'metadata lacks or has a bad components entry ({exc})') from None
    for key, a in arrays.items():
        group, _, name = key.partition('.')
        if not name:
            raise ModelFileError(path, f'array {key!r} has no component prefix')
        if groups.get(name, group) != group:
            raise ModelFileError(path, f'array {key!r} belongs to {groups[name]!r}, not {group!r}')
        plain[name] = a
        if key in manifest:
            plain_manifest[name] = manifest[key]
    return doc, plain, plain_manifest


def load_model(path):
    """Read a model file written by :func:`save_model` (version 3 or 2, or version 1) -> a
    fitted StarModel."""
    from .model import StarModel
    path = Path(path)
    doc, arrays = _read(path)
    doc, arrays, manifest = _upgrade(path, doc, arrays)
    (K, n, m, d), kind, dynamics, offset = _layout(path, doc)
    groups = (doc.get('components') or {}).get('dynamics', {}).get('groups')
    spec = _feature_spec(path, doc, n, d)
    expected = StarParams.shapes_for(kind, K, n, m, d, spec.premap_dim)
    _check_arrays(path, arrays, manifest, expected, (K, n, m, d))
    if not (np.array_equal(spec.matrix, arrays['feature_matrix'])
            and np.array_equal(spec.offset, arrays['feature_offset'])):
        raise ModelFileError(path, 'feature_spec does not match feature_matrix/feature_offset')
    try:
        params = StarParams.create(kind=kind, feature_ops=spec.ops,
                                   **{k: arrays[k] for k in expected})
    except ValueError as exc:
        raise ModelFileError(path, f'invalid parameters ({exc})') from None
    for key, size in (('state_names', n), ('action_names', m), ('phase_names', K)):
        v = doc.get(key)
        if v is not None and len(v) != size:
            raise ModelFileError(path, f'{key} has {len(v)} entries, expected {size}')
    hyper = {k: v for k, v in (doc.get('hyperparameters') or {}).items()
             if k in _HYPERPARAMETERS}
    A = params.A[0] if dynamics == 'b_only' and not groups else None
    model = StarModel.from_params(params, features=spec, transitions=kind, dynamics=dynamics,
                                  A=A, offset=offset, dynamics_groups=groups,
                                  state_names=doc.get('state_names'),
                                  action_names=doc.get('action_names'),
                                  phase_names=doc.get('phase_names'), **hyper)
    model.training_summary_ = doc.get('training_summary') or {}
    model.metadata_ = doc.get('metadata') or {}
    model.file_metadata_ = doc
    return model


def _layout(path, doc):
    """((K, n, m, d), transitions kind, dynamics mode, offset) of a model file's metadata."""
    try:
        K, n, m, d = (int(doc[k]) for k in ('n_phases', 'n_state', 'n_action', 'n_features'))
        comp = doc['components']
        kind, dynamics = comp['transitions'], comp['dynamics']['mode']
        offset = bool(comp['dynamics'].get('offset', dynamics == 'full'))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelFileError(path, f'metadata lacks or has a bad field ({exc})') from None
    try:
        transitions_class(kind)
    except ValueError:
        kind = None
    if kind is None or dynamics not in ('full', 'b_only'):
        raise ModelFileError(path, f'unknown transitions {comp.get("transitions")!r} or '
                                   f'dynamics {dynamics!r}')
    return (K, n, m, d), kind, dynamics, offset


def _check_arrays(path, arrays, manifest, expected, dims) -> None:
    """Every ``expected`` array present, float, of its shape and matching its checksum."""
    K, n, m, d = dims
    for name, shape in expected.items():
        if name not in arrays:
            raise ModelFileError(path, f'missing array {name!r}')
        a = arrays[name]
        if a.dtype.kind != 'f':
            raise ModelFileError(path, f'array {name!r} has dtype {a.dtype}, expected float')
        if a.shape != shape:
            raise ModelFileError(path, f'array {name!r} has shape {a.shape}, expected {shape} '
                                       f'(K={K}, n={n}, m={m}, d={d})')
        entry = manifest.get(name)
        if entry is not None and entry.get('sha256') != _sha(a.astype(np.float64)):
            raise ModelFileError(path, f'array {name!r} does not match its checksum (corrupt file)')


def _feature_spec(path, doc, n: int, d: int) -> FeatureSpec:
    """The file's feature spec, checked against its sizes and its version."""
    try:
        spec = FeatureSpec.from_dict(doc['feature_spec'])
    except (KeyError, TypeError, FeatureSpecError) as exc:
        raise ModelFileError(path, f'bad feature_spec ({exc})') from None
    if spec.dim != d or spec.n_state != n:
        raise ModelFileError(path, f'feature_spec has {spec.dim} features over {spec.n_state} '
                                   f'states, arrays say d={d}, n={n}')
    if not spec.is_linear and doc['format_version'] < NONLINEAR_FEATURES_VERSION:
        raise ModelFileError(path, f"feature_spec has nonlinear terms, which need format version "
                                   f"{NONLINEAR_FEATURES_VERSION} (the file says "
                                   f"{doc['format_version']})")
    return spec
