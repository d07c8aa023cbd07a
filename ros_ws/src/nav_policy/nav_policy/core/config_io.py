"""Frozen dataclass configs to and from JSON-able dicts (a training run's ``config.json``, read back on resume).

:func:`config_from_dict` rebuilds nested dataclasses from their type hints: a field typed with a dataclass (or
``X | None``) is rebuilt from its dict, a tuple-typed field from its list (nested lists become tuples); a key
the dict lacks takes the field's default (a run saved before a field was added still loads); an unknown key
is an error (a typo or a field since removed must not be ignored silently).
"""
from __future__ import annotations

import dataclasses
import json
import types
import typing


def config_to_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=float))


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


def _convert(hint, value):
    if value is None:
        return None
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        for a in options:
            if dataclasses.is_dataclass(a) and isinstance(value, dict):
                return config_from_dict(a, value)
        return _convert(options[0], value) if len(options) == 1 else value
    if dataclasses.is_dataclass(hint) and isinstance(value, dict):
        return config_from_dict(hint, value)
    if hint is tuple or origin is tuple:
        return _tuples(value)
    return value


def config_from_dict(cls, data: dict):
    """An instance of the dataclass ``cls`` from ``data`` (as :func:`config_to_dict` wrote it)."""
    if not isinstance(data, dict):
        raise ValueError(f'{cls.__name__}: expected a dict, got {type(data).__name__}')
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f'{cls.__name__}: unknown fields {unknown}')
    return cls(**{k: _convert(hints[k], v) for k, v in data.items()})
