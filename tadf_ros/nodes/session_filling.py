"""Parameters that fill a field of the deformation session's configuration (``filling``)."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from tadf_ros.pipeline.session_config import SessionConfig
from tadf_ros.ros.parameters import ParameterSpec

SESSION = SessionConfig()


def field_at(config: Any, dotted: str) -> Any:
    """The field ``dotted`` ('a.b': field b of its field a) of ``config``."""
    for name in dotted.split('.'):
        config = getattr(config, name)
    return config


def filling(
    name: str,
    fills: str | tuple[str, ...],
    description: str,
    minimum: float | None = None,
    maximum: float | None = None,
    **options: Any,
) -> ParameterSpec:
    """A parameter that sets ``fills`` (SessionConfig fields, dotted for a field of a nested
    configuration), with the default of the first."""
    targets = (fills,) if isinstance(fills, str) else fills
    return ParameterSpec(
        name, field_at(SESSION, targets[0]), description, minimum, maximum, fills=targets, **options
    )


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
    """A parameter ``<prefix>.<field>`` filling the session field ``<fills>.<field>`` (fills:
    the prefix) for every field of ``config_type`` whose metadata describes it
    (``tadf_ros.described``)."""
    return [
        filling(
            f'{prefix}.{spec.name}',
            f'{fills or prefix}.{spec.name}',
            spec.metadata['description'],
            *spec.metadata['range'],
        )
        for spec in fields(config_type)
        if 'description' in spec.metadata
    ]
