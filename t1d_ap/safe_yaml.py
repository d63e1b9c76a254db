"""A bounded YAML reader for user files: size, values, nesting; no aliases, no duplicate keys.

``yaml.safe_load`` builds no objects, but it still expands aliases (a 509-byte "billion laughs"
file never finishes), recurses once per nesting level (a deep file ends in RecursionError),
keeps the last of two equal keys (a typo'd second ``seed:`` silently wins) and takes minutes
over a large file. This loader refuses all of these: the file size is checked before a byte is
parsed, and composing stops at the first alias, the first duplicate key, too deep a nesting or
too many values.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from yaml.composer import Composer
from yaml.constructor import SafeConstructor
from yaml.resolver import Resolver

if yaml.__with_libyaml__:   # libyaml's scanner and parser (5x faster); the composer is ours
    from yaml._yaml import CParser as _Parser
else:  # pragma: no cover - PyYAML built without libyaml
    from yaml.parser import Parser
    from yaml.reader import Reader
    from yaml.scanner import Scanner

    class _PyParser(Reader, Scanner, Parser):
        """The pure-Python reader, scanner and parser."""

        def __init__(self, stream):
            Reader.__init__(self, stream)
            Scanner.__init__(self)
            Parser.__init__(self)

    _Parser = _PyParser


class YamlInputError(ValueError):
    """A YAML file that is too big, too deep, not YAML, or uses a refused construct."""


class _BoundedLoader(Composer, _Parser, SafeConstructor, Resolver):
    """Safe loader that refuses anchors, aliases, duplicate keys, deep nesting, many values."""

    def __init__(self, stream, max_depth: int, max_nodes: int):
        _Parser.__init__(self, stream)
        Composer.__init__(self)
        SafeConstructor.__init__(self)
        Resolver.__init__(self)
        self.max_depth, self.max_nodes = max_depth, max_nodes
        self._depth = self._nodes = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        self._nodes += 1
        if self._nodes > self.max_nodes:
            raise yaml.composer.ComposerError(
                None, None, f'more than {self.max_nodes} values', event.start_mark)
        if isinstance(event, yaml.AliasEvent):
            raise yaml.composer.ComposerError(
                None, None, f'alias *{event.anchor} is not allowed (write the value out)',
                event.start_mark)
        if getattr(event, 'anchor', None) is not None:
            raise yaml.composer.ComposerError(
                None, None, f'anchor &{event.anchor} is not allowed (aliases are refused)',
                event.start_mark)
        self._depth += 1
        try:
            if self._depth > self.max_depth:
                raise yaml.composer.ComposerError(
                    None, None, f'nested deeper than {self.max_depth} levels', event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:
                continue  # unhashable: the base class reports it
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    None, None, f'duplicate key {key!r}', key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def _one_line(exc: yaml.YAMLError) -> str:
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        where = f' (line {mark.line + 1}, column {mark.column + 1})' if mark else ''
        text = ' '.join(p for p in (exc.context, exc.problem) if p)
        return ' '.join(text.split()) + where
    return ' '.join(str(exc).split())


def load_bounded(path: str | Path, max_bytes: int, max_depth: int = 16,
                 max_nodes: int = 20000):
    """Return the data of YAML file ``path``, or raise YamlInputError with a one-line message.

    Parameters
    ----------
    path : str or Path
        The file.
    max_bytes : int
        Largest accepted file, bytes; checked before parsing (a device or pipe is read only up
        to one byte past it).
    max_depth : int
        Deepest accepted nesting of mappings and lists, levels.
    max_nodes : int
        Most scalars, lists and mappings in the file (bounds the parse time).
    """
    path = Path(path)
    try:
        with open(path, 'rb') as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise YamlInputError(f'{path}: cannot read: {exc.strerror}') from None
    if len(raw) > max_bytes:
        raise YamlInputError(f'{path}: larger than {max_bytes} bytes; not read')
    loader = None
    try:
        loader = _BoundedLoader(raw, max_depth, max_nodes)
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        raise YamlInputError(f'{path}: not valid YAML: {_one_line(exc)}') from None
    except (ValueError, RecursionError) as exc:  # e.g. an integer of more than 4300 digits
        raise YamlInputError(f'{path}: not valid YAML: {" ".join(str(exc).split())}') from None
    finally:
        if loader is not None:
            loader.dispose()
