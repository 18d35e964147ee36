"""Configuration fields that say what their parameter says of them (nerfstudio's documented
configs, generate_parameter_library's one source): the nodes declare their parameters from
these fields' descriptions and ranges."""

from __future__ import annotations

from dataclasses import field
from typing import Any


def described(
    default: object,
    description: str,
    minimum: float | None = None,
    maximum: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field with ``default`` and its parameter's one-sentence description, range
    (none for a flag or a string) and choices (for a string)."""
    return field(
        default=default,
        metadata={'description': description, 'range': (minimum, maximum), 'choices': choices},
    )
