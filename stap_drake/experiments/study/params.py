"""A study's parameters: names, values and the scenario they override."""

from __future__ import annotations

import dataclasses
import json

from stap_drake.errors import ScenarioError
from stap_drake.scenario import Scenario


def resolve_param(base: Scenario, name: str) -> str:
    """The dotted scenario path of a parameter name.

    A bare name is a planner field (``k_a`` -> ``planner.k_a``) or else a
    top-level scenario field (``duration_s``); a dotted name is used as given.

    Raises:
        ScenarioError: the name is unknown or not a number/string/bool field.
    """
    planner_fields = {f.name for f in dataclasses.fields(base.planner)}
    top_fields = {f.name for f in dataclasses.fields(base)}
    if "." in name:
        path = name
    elif name in planner_fields:
        path = f"planner.{name}"
    elif name in top_fields:
        path = name
    else:
        raise ScenarioError(f"--param: unknown parameter {name!r}")
    obj = base
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {
            f.name for f in dataclasses.fields(obj)
        }:
            raise ScenarioError(f"--param: unknown parameter {name!r}")
        obj = getattr(obj, part)
    if obj is not None and not isinstance(obj, bool | int | float | str):
        raise ScenarioError(f"--param: {name!r} is not a scalar parameter")
    return path


def _parse_value(text: str, current, name: str):
    text = text.strip()
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ScenarioError(f"--param: {name}: expected true/false, got {text!r}")
        return text.lower() == "true"
    if isinstance(current, str):
        if not text:
            raise ScenarioError(f"--param: {name}: empty value")
        return text
    try:
        return float(text)
    except ValueError:
        raise ScenarioError(f"--param: {name}: {text!r} is not a number") from None


def parse_param(base: Scenario, spec: str) -> tuple[str, list]:
    """Parses ``NAME=V1,V2,...`` into ``(dotted path, values)``.

    Raises:
        ScenarioError: malformed spec, unknown name, or a value of the wrong type.
    """
    name, sep, values = spec.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise ScenarioError(f"--param: expected NAME=V1,V2,..., got {spec!r}")
    path = resolve_param(base, name)
    current = base
    for part in path.split("."):
        current = getattr(current, part)
    parsed = [_parse_value(v, current, name) for v in values.split(",")]
    return path, parsed


def parse_laws(text: str) -> list[str]:
    """Parses ``--laws a,b,c``; raises ScenarioError on an unknown or repeated law."""
    from stap_drake.numerics.laws import ALL_LAWS

    laws = [w.strip() for w in text.split(",") if w.strip()]
    if not laws:
        raise ScenarioError("--laws: expected a comma-separated list of laws")
    for law in laws:
        if law not in ALL_LAWS:
            raise ScenarioError(f"--laws: {law!r} is not one of {', '.join(ALL_LAWS)}")
    if len(set(laws)) != len(laws):
        raise ScenarioError("--laws: a law is listed twice")
    from stap_drake.baselines import require_extra

    for law in laws:
        require_extra(law, "--laws")
    return laws


def _nested(overrides: dict) -> dict:
    out: dict = {}
    for path, value in overrides.items():
        node = out
        *parents, leaf = path.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def apply_overrides(base: Scenario, overrides: dict) -> Scenario:
    """A new, validated scenario: ``base`` with dotted-path ``overrides`` (base unchanged).

    Raises:
        ScenarioError: the result is not a valid scenario.
    """
    from stap_drake.scenario import override_scenario

    text = json.dumps(_nested(overrides))
    return override_scenario(base, text, where=text)
