"""The typed walk over a scenario's raw YAML, before ``yaml_load_typed`` sees it.

``yaml_load_typed`` names only the last key of a mismatch; this walk knows
the whole dotted path (``obstacles[1].motion.radiuss``), suggests the field
that was meant ("did you mean 'radius_m'?"), lists the tags a tagged field
accepts and points at the YAML line and column. The schema is read from the
dataclasses' type annotations, so every field, present or future, is covered.
"""

import collections.abc
import dataclasses
import difflib
import types
import typing
from pathlib import Path

import yaml
from pydrake.common import pretty_class_name
from pydrake.common.yaml import yaml_load

from stap_drake.errors import ScenarioError


def first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def variant_tags(annotation) -> list[str]:
    """The YAML tags a tagged field accepts, from its type annotation.

    ``Static | ConstantVelocity`` gives ``["!Static", "!ConstantVelocity"]``
    (the names ``yaml_load_typed`` matches tags against); a field that is not
    a union of classes gives ``[]``.
    """
    return [
        f"!{pretty_class_name(a).split('[', 1)[0]}"
        for a in typing.get_args(annotation)
        if isinstance(a, type) and a is not type(None) and a not in _SCALARS
    ]


_SCALARS = (bool, int, float, str)


class _Problem(Exception):
    """A schema mismatch at ``path`` (a list of keys and indices) of the YAML data."""

    def __init__(self, path: list, message: str, *, at_key: bool = False, repeated=False):
        super().__init__(message)
        self.path = path
        self.message = message
        #: Point at the key itself (an unknown key) rather than at its value.
        self.at_key = at_key
        #: Point at the key's last occurrence (a repeated key).
        self.repeated = repeated


def _dotted(path: list) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _kind(value) -> str:
    if isinstance(value, dict):
        tag = value.get("_tag")
        return f"a mapping tagged {tag}" if tag else "a mapping"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "null"
    return repr(value)


def _check_yaml(value, schema, path: list) -> None:
    """Checks raw YAML data (``pydrake.common.yaml.yaml_load``) against ``schema``.

    Mirrors what ``yaml_load_typed`` accepts, but raises a :class:`_Problem`
    that knows where it is, so the message can name the dotted path (and the
    line) instead of the last key. Tag lists come from the type annotations,
    so every tagged field, present or future, is covered.
    """
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if schema is typing.Any:
        return
    if schema in (float, int):
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise _Problem(path, f"expected a number, got {_kind(value)}")
        if isinstance(value, str):
            try:
                schema(value)
            except ValueError:
                raise _Problem(path, f"expected a number, got {value!r}") from None
        elif schema is int and isinstance(value, float) and not value.is_integer():
            raise _Problem(path, f"expected an integer, got {value!r}")
        return
    if schema is bool:
        if not isinstance(value, bool) and value not in ("true", "false"):
            raise _Problem(path, f"expected true or false, got {_kind(value)}")
        return
    if schema is str:
        if not isinstance(value, str):
            raise _Problem(path, f"expected a string, got {_kind(value)}")
        return
    if origin in (list, typing.List):  # noqa: UP006 -- matches what pydrake accepts
        if not isinstance(value, list):
            raise _Problem(path, f"expected a list, got {_kind(value)}")
        for i, item in enumerate(value):
            _check_yaml(item, args[0], [*path, i])
        return
    if origin in (dict, collections.abc.Mapping):
        if not isinstance(value, dict):
            raise _Problem(path, f"expected a mapping, got {_kind(value)}")
        for key, item in value.items():
            _check_yaml(item, args[1], [*path, key])
        return
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None:
            if type(None) in args:
                return
            raise _Problem(path, "expected a value, got null")
        if len(options) == 1:  # Optional[X]
            _check_yaml(value, options[0], path)
            return
        tags = variant_tags(schema)
        if isinstance(value, dict) and "_tag" in value:
            tag = value["_tag"]
            for option in options:
                if f"!{pretty_class_name(option).split('[', 1)[0]}" == tag:
                    _check_yaml({k: v for k, v in value.items() if k != "_tag"}, option, path)
                    return
            raise _Problem(path, f"unknown tag {tag}; expected one of {', '.join(tags)}")
        if isinstance(value, dict):
            _check_yaml(value, options[0], path)  # untagged: the first option, as pydrake
            return
        if type(value) in args or not tags:
            return
        raise _Problem(path, f"expected one of {', '.join(tags)}, got {_kind(value)}")
    if dataclasses.is_dataclass(schema):
        name = schema.__name__
        if not isinstance(value, dict):
            raise _Problem(path, f"expected a mapping of {name} fields, got {_kind(value)}")
        if "_tag" in value:
            raise _Problem(path, f"{name} takes no tag, got {value['_tag']}")
        hints = typing.get_type_hints(schema)
        fields = [f.name for f in dataclasses.fields(schema)]
        for key, item in value.items():
            if key not in fields:
                close = difflib.get_close_matches(str(key), fields, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise _Problem([*path, key], f"unknown field{hint}", at_key=True)
            _check_yaml(item, hints[key], [*path, key])
        return
    # Anything else (Path, numpy arrays, ...) is left to yaml_load_typed.


def _check_unique_keys(node, path: list) -> None:
    """PyYAML keeps the last of repeated keys silently; a scenario must not repeat one."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for key, child in node.value:
            if key.value in seen:
                raise _Problem([*path, key.value], "repeated key", at_key=True, repeated=True)
            seen.add(key.value)
            _check_unique_keys(child, [*path, key.value])
    elif isinstance(node, yaml.SequenceNode):
        for i, child in enumerate(node.value):
            _check_unique_keys(child, [*path, i])


def _node_mark(node, path: list, at_key: bool, repeated: bool = False):
    """The start mark of the YAML node at ``path`` (or of the deepest one that exists).

    ``at_key``: the mark of the last key rather than of its value;
    ``repeated``: of the last occurrence of that key (a repeated key).
    """
    mark = node.start_mark if node is not None else None
    for i, part in enumerate(path):
        final = i == len(path) - 1
        if isinstance(node, yaml.MappingNode):
            matches = [(k, v) for k, v in node.value if k.value == part]
            if not matches:
                return mark
            key, node = matches[-1] if final and repeated else matches[0]
            mark = key.start_mark if final and at_key else node.start_mark
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return mark
            node = node.value[part]
            mark = node.start_mark
        else:
            return mark
    return mark


def _at(mark) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def parse(where: str, *, data: str | None = None, filename: str | None = None):
    """Parses YAML text or a file into (raw data, node tree); syntax errors name line and column."""
    text = data if data is not None else Path(filename).read_text()
    try:
        empty = not text.strip()  # pydrake's yaml_load takes "" for "no data given"
        raw = None if empty else yaml_load(data=text)
        node = None if empty else yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        context = f" ({e.context})" if e.context else ""
        raise ScenarioError(f"{where}, {_at(e.problem_mark)}: {e.problem}{context}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: {first_line(e)}") from None
    return raw, node


def check_document(where: str, raw, node, schema, *, child_name: str | None = None) -> None:
    """Checks a parsed document against ``schema`` (the Scenario dataclass); raises
    ScenarioError naming the file, the dotted path and the line."""
    if child_name is not None:
        if not isinstance(raw, dict) or child_name not in raw:
            names = ", ".join(str(k) for k in raw) if isinstance(raw, dict) else ""
            raise ScenarioError(
                f"{where}: --scenario-name {child_name!r} is not an entry of the file"
                + (f" (entries: {names})" if names else "")
            )
        raw = raw[child_name]
        node = _child_node(node, child_name)
        where = f"{where} [{child_name}]"
    try:
        _check_unique_keys(node, [])
        _check_yaml(raw, schema, [])
    except _Problem as p:
        mark = _node_mark(node, p.path, p.at_key, p.repeated)
        at = f", {_at(mark)}" if mark is not None else ""
        name = _dotted(p.path)
        field_part = f"{name}: " if name else ""
        raise ScenarioError(f"{where}{at}: {field_part}{p.message}") from None


def _child_node(node, name):
    if isinstance(node, yaml.MappingNode):
        for key, child in node.value:
            if key.value == name:
                return child
    return None
