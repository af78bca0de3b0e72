"""YAML from careless or hostile hands: ``yaml.safe_load`` with bounds, and one-line errors.

The task spec, the control spec and the other YAML files star_ros reads itself go through
:func:`load_yaml_file` (or :func:`load_yaml_text`).  On top of ``yaml.safe_load`` (no Python
objects are ever built) it refuses, with a :class:`YamlLimitError` naming the file, the line
and, where there is one, the key:

* files larger than :data:`MAX_BYTES` (a task spec is a few KB);
* text that is not UTF-8 (a latin-1 comment says where the bad byte is);
* nesting deeper than :data:`MAX_DEPTH` levels (checked while composing, so 20,000 nested
  lists never reach Python's recursion limit);
* a document that, with its aliases expanded, holds more than :data:`MAX_NODES` nodes (the
  "billion laughs" alias bomb: small on disk, exponential once copied or serialized), and an
  alias that refers to the node it is in (a self-referencing structure);
* a key given twice in one mapping (YAML keeps the last silently).

The pure-Python loader is used on purpose: libyaml's composer recurses in C, where no
recursion limit applies.  Files this small parse in milliseconds either way.
"""
from __future__ import annotations

import re
from pathlib import Path

import yaml

__all__ = ['MAX_BYTES', 'MAX_DEPTH', 'MAX_NODES', 'YamlLimitError', 'load_yaml_file',
           'load_yaml_text']

MAX_BYTES = 1 << 20          # 1 MiB
MAX_DEPTH = 32               # levels of nested mappings/sequences
MAX_NODES = 100_000          # nodes of the document with every alias expanded


class YamlLimitError(ValueError):
    """A YAML file refused: unreadable, not UTF-8, not YAML, or beyond a bound (one line)."""


class _BoundedLoader(yaml.SafeLoader):
    """``SafeLoader`` that counts nesting while composing and refuses repeated keys."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0
        self._top_key = None       # the top-level key being composed, for the error message

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth == 2 and isinstance(index, yaml.ScalarNode):
                self._top_key = index.value
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                where = f'{self._top_key}: ' if self._top_key is not None else ''
                raise YamlLimitError(f'{where}line {mark.line + 1}: nested deeper than '
                                     f'{MAX_DEPTH} levels')
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            if key is not None and key in seen:
                raise YamlLimitError(f'line {key_node.start_mark.line + 1}: key {key!r} '
                                     f'given twice')
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _children(node) -> list[tuple[str, yaml.Node]]:
    """``(key, child)`` pairs of a node (sequence items as ``[i]``)."""
    if isinstance(node, yaml.MappingNode):
        out = []
        for k, v in node.value:
            name = k.value if isinstance(k, yaml.ScalarNode) else '?'
            out += [(f'{name} (key)', k), (str(name), v)]
        return out
    if isinstance(node, yaml.SequenceNode):
        return [(f'[{i}]', v) for i, v in enumerate(node.value)]
    return []


def _join(path: str, key: str) -> str:
    if len(path) > 60:                 # an error names the key, not a path through a bomb
        return path if path.endswith('...') else path + '...'
    if key.startswith('['):
        return path + key
    return f'{path}.{key}' if path else key


def _expanded_size(root) -> int:
    """Nodes of the document with aliases expanded (a shared node counts every time it is
    used); refuses a cycle (an alias inside the node it names), sizes over MAX_NODES and
    depths over MAX_DEPTH, naming the key.  Iterative: an alias chain may be as long as
    the file allows."""
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    on_path: set[int] = set()
    stack = [(root, '', False)]
    while stack:
        node, path, done = stack.pop()
        if done:
            on_path.discard(id(node))
            kids = [c for _, c in _children(node)]
            total = 1 + sum(size[id(c)] for c in kids)
            depth[id(node)] = 1 + max((depth[id(c)] for c in kids), default=0)
            if depth[id(node)] > MAX_DEPTH + 1:
                raise YamlLimitError(f'{path or "the document"}: nested deeper than {MAX_DEPTH} '
                                     f'levels through aliases')
            if total > MAX_NODES:
                raise YamlLimitError(f'{path or "the document"}: expands to more than '
                                     f'{MAX_NODES} nodes through aliases (an alias bomb?)')
            size[id(node)] = total
            continue
        if id(node) in size:
            continue
        on_path.add(id(node))
        stack.append((node, path, True))
        for key, child in _children(node):
            if id(child) in on_path:
                raise YamlLimitError(f'{_join(path, key)}: an alias refers to a node that '
                                     f'contains it (line {child.start_mark.line + 1}); a '
                                     f'self-referencing structure is not allowed')
            if id(child) not in size:
                stack.append((child, _join(path, key), False))
    return size[id(root)]


_FLOW = re.compile(r'[\[\]{}"\'#\n]')
_TOP_KEY = re.compile(r'^([A-Za-z_][\w-]*)[ \t]*:', re.MULTILINE)


def _flow_depth_problem(text: str) -> str | None:
    """Flow nesting (``[[[...``) deeper than MAX_DEPTH, found by a linear scan of brackets
    outside quotes and comments, before the parser meets it (the pure-Python scanner is
    slow on deep flow collections).  Approximate in that it does not parse: only a bound."""
    depth, line, quote, comment = 0, 1, None, False
    for m in _FLOW.finditer(text):
        c, i = m.group(), m.start()
        if c == '\n':
            line, comment = line + 1, False
            continue
        if comment:
            continue
        if quote:
            if c == quote and not (quote == '"' and _escaped(text, i)):
                quote = None
        elif c in '"\'':
            quote = c
        elif c == '#' and (i == 0 or text[i - 1] in ' \t\n'):
            comment = True
        elif c in '[{':
            depth += 1
            if depth > MAX_DEPTH:
                keys = _TOP_KEY.findall(text, 0, i)
                where = f'{keys[-1]}: ' if keys else ''
                return f'{where}line {line}: nested deeper than {MAX_DEPTH} levels'
        elif c in ']}':
            depth = max(0, depth - 1)
    return None


def _escaped(text: str, i: int) -> bool:
    n = 0
    while i - n - 1 >= 0 and text[i - n - 1] == '\\':
        n += 1
    return n % 2 == 1


def load_yaml_text(text: str, source: str):
    """The Python value of one YAML document, bounded as the module says; errors name
    ``source``."""
    problem = _flow_depth_problem(text)
    if problem:
        raise YamlLimitError(f'{source}: {problem}')
    loader = None
    try:
        loader = _BoundedLoader(text)      # checks the characters: may raise already
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node)
        return loader.construct_document(node)
    except YamlLimitError as exc:
        raise YamlLimitError(f'{source}: {exc}') from None
    except yaml.YAMLError as exc:
        first = ' '.join(str(exc).split())
        raise YamlLimitError(f'{source}: not valid YAML ({first})') from None
    finally:
        if loader is not None:
            loader.dispose()


def read_text_bounded(path: str | Path, source: str | None = None) -> str:
    """The UTF-8 text of a file of at most MAX_BYTES, or a one-line YamlLimitError."""
    path = Path(path)
    src = source or str(path)
    try:
        with open(path, 'rb') as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise YamlLimitError(f'{src}: cannot read ({exc.strerror or exc})') from None
    if len(data) > MAX_BYTES:
        raise YamlLimitError(f'{src}: larger than {MAX_BYTES} bytes; not a spec file')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b'\n') + 1
        raise YamlLimitError(f'{src}: line {line}: byte 0x{data[exc.start]:02x} is not UTF-8 '
                             f'(save the file as UTF-8)') from None


def load_yaml_file(path: str | Path, source: str | None = None):
    """:func:`load_yaml_text` of a file read with :func:`read_text_bounded`."""
    src = source or str(path)
    return load_yaml_text(read_text_bounded(path, src), src)
