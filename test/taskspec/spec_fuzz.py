"""A seeded mutation fuzzer of the shipped task specs (``config/*.yaml`` with a ``task:`` key).

``mutations(seed, n)`` yields ``(case_name, file_bytes, key)`` triples: ``n`` random mutations
per shipped spec (a hostile value at a random key, a key deleted or renamed, a byte flipped
or the text cut) and, per spec, one case of every class of hostile input known to have
broken the trainer or the estimator (``CLASSES``).  ``key`` is the key the refusal must
name, where one is known (else None).  The same seed gives the same corpus.
"""
from __future__ import annotations

import copy
import random
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
RAW = '__raw_yaml_{}__'          # a placeholder replaced by raw YAML text after dumping


def shipped_specs() -> list[Path]:
    out = []
    for p in sorted((REPO / 'config').glob('*.yaml')):
        doc = yaml.safe_load(p.read_text())
        if isinstance(doc, dict) and 'task' in doc:
            out.append(p)
    return out


def _deep_list(depth: int) -> str:
    return '[' * depth + ']' * depth


def _alias_bomb(levels: int = 9, width: int = 10) -> str:
    parts = [f'l0: &l0 [{", ".join(["lol"] * width)}]']
    for i in range(1, levels):
        parts.append(f'l{i}: &l{i} [{", ".join([f"*l{i - 1}"] * width)}]')
    return '{' + ', '.join(parts) + '}'


#: the classes of hostile input found by hand, one case of each per spec (``_classes``)
CLASS_NAMES = ('latin1_comment', 'list_as_topic', 'float_1e300_gap', 'int_401_digits_tolerance',
               'non_ascii_topic', 'spaced_topic', 'digit_topic', 'nested_20000',
               'n_phases_1e18', 'period_1e-12', 'period_1e-6', 'alias_bomb_model',
               'self_alias_model', 'alias_bomb_control', 'self_alias_control')

#: hostile values put at a random key
VALUES = [[], {}, None, True, -1, 0, 1.0e300, -1.0e300, float('nan'), float('inf'), '',
          'é_topic', 'a topic', '1topic', 'a//b', 'x' * 5000, 10 ** 18, ['hand_pose'],
          {'type': ['x']}, RAW.format('digits'), RAW.format('deep')]
RAW_TEXT = {RAW.format('digits'): '1' * 401, RAW.format('deep'): _deep_list(20000),
            RAW.format('bomb'): _alias_bomb(), RAW.format('self'): '&s [1, *s]'}


def _paths(doc, prefix=()):
    """Every key path of ``doc`` (mappings and lists)."""
    items = doc.items() if isinstance(doc, dict) else (
        enumerate(doc) if isinstance(doc, list) else ())
    for k, v in items:
        yield prefix + (k,)
        yield from _paths(v, prefix + (k,))


def _key(path) -> str:
    out = ''
    for k in path:
        out += f'[{k}]' if isinstance(k, int) else (f'.{k}' if out else str(k))
    return out


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
    node[path[-1]] = value


def _dump(doc) -> str:
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=10 ** 6)
    for placeholder, raw in RAW_TEXT.items():
        text = text.replace(f"'{placeholder}'", raw).replace(placeholder, raw)
    return text


def _classes(doc: dict, text: str) -> list[tuple[str, str, str | None]]:
    """One case per class of hostile input found by hand (latin-1 comment, list as a topic,
    huge numbers, bad topic names, deep nesting, huge n_phases, tiny periods, alias bombs
    and self-references under unvalidated sections)."""
    raw = text.encode()
    cut = raw.index(b'\n') + 1
    out = [('latin1_comment', raw[:cut] + b'# caf\xe9 (latin-1)\n' + raw[cut:], None)]

    def case(name, key, path, value):
        d = copy.deepcopy(doc)
        _set(d, path, value)
        out.append((name, _dump(d).encode(), key))

    first = next(iter(doc['topics']))
    chan = ('state', 0, 'topic')
    case('list_as_topic', 'state[0].topic', chan, [doc['state'][0]['topic']])
    case('float_1e300_gap', 'step.episode_gap', ('step', 'episode_gap'), 1.0e300)
    case('int_401_digits_tolerance', 'step.tolerance', ('step', 'tolerance'),
         RAW.format('digits'))
    for name, bad in (('non_ascii_topic', 'händ_pose'), ('spaced_topic', 'hand pose'),
                      ('digit_topic', '2hand')):
        d = copy.deepcopy(doc)
        d['topics'] = {(bad if k == first else k): v for k, v in d['topics'].items()}
        out.append((name, _dump(d).encode(), f'topics.{bad}'))
    case('nested_20000', 'model', ('model',), RAW.format('deep'))
    case('n_phases_1e18', 'model.n_phases', ('model', 'n_phases'), 10 ** 18)
    for name, period in (('period_1e-12', 1.0e-12), ('period_1e-6', 1.0e-6)):
        d = copy.deepcopy(doc)
        d['step'] = {'period': period, 'tolerance': 0.02, 'episode_gap': 0.5}
        out.append((name, _dump(d).encode(), 'step.period'))
    for section in ('model', 'control'):
        case(f'alias_bomb_{section}', section, (section, 'extra'), RAW.format('bomb'))
        case(f'self_alias_{section}', section, (section, 'extra'), RAW.format('self'))
    assert tuple(name for name, _, _ in out) == CLASS_NAMES
    return out


def _random(doc: dict, text: str, rng: random.Random):
    """One random mutation: (kind, text, None)."""
    kind = rng.choice(['value', 'value', 'value', 'delete', 'rename', 'flip', 'cut'])
    if kind in ('flip', 'cut'):
        data = bytearray(text.encode())
        i = rng.randrange(len(data))
        if kind == 'cut':
            return f'cut at byte {i}', bytes(data[:i]), None
        data[i] ^= 1 << rng.randrange(8)
        return f'flip at byte {i}', bytes(data), None
    d = copy.deepcopy(doc)
    path = rng.choice(list(_paths(d)))
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    if kind == 'delete':
        del parent[path[-1]]
    elif kind == 'rename' and isinstance(parent, dict):
        parent[f'{path[-1]}_typo'] = parent.pop(path[-1])
    else:
        kind = f'value {_key(path)}'
        parent[path[-1]] = copy.deepcopy(rng.choice(VALUES))
    return kind, _dump(d).encode(), None


def mutations(seed: int, n: int):
    """``(case name, file bytes, key to name or None)`` of every shipped spec."""
    rng = random.Random(seed)
    for spec in shipped_specs():
        text = spec.read_text()
        doc = yaml.safe_load(text)
        for name, mutated, key in _classes(doc, text):
            yield f'{spec.stem}:{name}', mutated, key
        for i in range(n):
            kind, mutated, key = _random(doc, text, rng)
            yield f'{spec.stem}:{i}:{kind}', mutated, key
