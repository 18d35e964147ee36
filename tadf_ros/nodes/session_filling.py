"""Parameters that fill a field of the deformation session's configuration (``filling``)."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from tadf_ros.pipeline.session_config import SessionConfig
from tadf_ros.ros.parameters import ParameterSpec, config_parameters, described_parameter

SESSION = SessionConfig()


def field_at(config: Any, dotted: str) -> Any:
    """The field ``dotted`` ('a.b': field b of its field a) of ``config``."""
    for name in dotted.split('.'):
        config = getattr(config, name)
    return config


def filling(
    name: str,
    fills: str | tuple[str, ...],
    description: str | None = None,
    minimum: float | None = None,
    maximum: float | None = None,
    **options: Any,
) -> ParameterSpec:
    """A parameter that sets ``fills`` (SessionConfig fields, dotted for a field of a nested
    configuration), with the default of the first, and its description, range and choices
    where that field carries them (``tadf_ros.described``)."""
    targets = (fills,) if isinstance(fills, str) else fills
    default = field_at(SESSION, targets[0])
    if description is None:
        parent, _, own = targets[0].rpartition('.')
        config = field_at(SESSION, parent) if parent else SESSION
        field = next(spec for spec in fields(config) if spec.name == own)
        return described_parameter(name, field, default, fills=targets, **options)
    return ParameterSpec(name, default, description, minimum, maximum, fills=targets, **options)


def with_fields(config: Any, fields: dict[str, Any]) -> Any:
    """``config`` with the dotted ``fields`` replaced ('a.b': field b of its field a)."""
    own: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for target, value in fields.items():
        head, _, rest = target.partition('.')
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            own[head] = value
    for head, inner in nested.items():
        own[head] = with_fields(getattr(config, head), inner)
    return replace(config, **own)


def described_parameters(
    prefix: str, config_type: type, fills: str | None = None
) -> list[ParameterSpec]:
    """``config_parameters(prefix, config_type)``, each filling the session field
    ``<fills>.<field>`` (fills: the prefix) with that field's default."""
    specs = []
    for spec in config_parameters(prefix, config_type):
        target = f'{fills or prefix}.{spec.name[len(prefix) + 1 :]}'
        specs.append(replace(spec, default=field_at(SESSION, target), fills=(target,)))
    return specs
