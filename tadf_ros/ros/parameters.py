"""Declared ROS parameters with descriptions and range checks, from a small spec table."""

from __future__ import annotations

from dataclasses import Field, dataclass, fields
from typing import Any

from tadf_ros.errors import ConfigError


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = True
    # the configuration fields the parameter sets (dotted for a field of a nested one)
    fills: tuple[str, ...] = ()

    def check(self, value: Any) -> Any:
        """``value`` as the parameter takes it (an integer for a float parameter as a float),
        or ConfigError naming the parameter: what declare() refuses, found before a node
        starts."""
        kind = type(self.default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not kind:
            raise ConfigError(
                f'parameter {self.name} must be of type {kind.__name__} (e.g. '
                f'{self.default!r}), got {value!r} ({type(value).__name__})'
            )
        bounded = self.minimum is not None and self.maximum is not None and kind in (int, float)
        if bounded and not self.minimum <= value <= self.maximum:
            raise ConfigError(
                f'parameter {self.name} must be within {self.minimum} .. {self.maximum}, '
                f'got {value!r}'
            )
        if self.choices and value not in self.choices:
            raise ConfigError(
                f'parameter {self.name} must be one of {", ".join(self.choices)}, got {value!r}'
            )
        return value


class ParameterValues(dict[str, Any]):
    """A node's parameter values by name, and by attribute: ``values.fit.track_px`` reads
    ``values['fit.track_px']``."""

    def __getattr__(self, name: str) -> Any:
        return _lookup(self, name)


class _ParameterGroup:
    """The parameters under one prefix ('fit.'), by attribute."""

    def __init__(self, values: ParameterValues, prefix: str) -> None:
        self._values, self._prefix = values, prefix

    def __getattr__(self, name: str) -> Any:
        return _lookup(self._values, self._prefix + name)


def _lookup(values: ParameterValues, name: str) -> Any:
    if name in values:
        return values[name]
    if any(key.startswith(f'{name}.') for key in values):
        return _ParameterGroup(values, f'{name}.')
    raise AttributeError(f'no parameter {name}')


def config_parameters(prefix: str, config_type: type) -> list[ParameterSpec]:
    """A parameter ``<prefix>.<field>`` for every field of ``config_type`` whose metadata
    describes it (``tadf_ros.described``), with the field's default."""
    return [
        described_parameter(f'{prefix}.{spec.name}', spec, spec.default)
        for spec in fields(config_type)
        if 'description' in spec.metadata
    ]


def described_parameter(name: str, field: Field, default: Any, **options: Any) -> ParameterSpec:
    """The parameter ``name`` with ``default`` and the description, range and choices that a
    ``described`` dataclass field carries."""
    metadata = field.metadata
    return ParameterSpec(
        name,
        default,
        metadata['description'],
        *metadata['range'],
        choices=metadata['choices'],
        **options,
    )


def config_from(values: dict[str, Any], prefix: str, config_type: type) -> Any:
    """``config_type`` with the values of its ``<prefix>.<field>`` parameters."""
    start = f'{prefix}.'
    return config_type(
        **{
            spec.name: values[start + spec.name]
            for spec in fields(config_type)
            if start + spec.name in values
        }
    )


# what rclpy declares on every node itself (a value given for one applies there)
RCLPY_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def take_given(node: Any, specs: list[ParameterSpec]) -> dict[str, Any]:
    """The parameters --ros-args, a params file or the constructor gave ``node`` (a node
    built with automatically_declare_parameters_from_overrides): name -> value, each
    undeclared again so that ``declare`` and the QoS overrides declare it with its descriptor
    (the value it was given still wins); those none of ``specs`` declares are logged."""
    given = {}
    for name in node.list_parameters([], 0).names:
        if name in RCLPY_PARAMETERS:
            continue
        given[name] = node.get_parameter(name).value
        node.undeclare_parameter(name)
    _warn_unknown(node, specs, given)
    return given


def declare(node: Any, specs: list[ParameterSpec], given: dict[str, Any]) -> ParameterValues:
    """Declare every parameter of ``specs`` on ``node`` (values from --params-file or overrides,
    ``given``, win) and return name -> value; ConfigError naming the parameter for an invalid
    value."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    values = ParameterValues()
    for spec in specs:
        descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        if spec.choices:
            descriptor.additional_constraints = f'one of: {", ".join(spec.choices)}'
        if spec.minimum is not None and isinstance(spec.default, bool) is False:
            if isinstance(spec.default, int):
                descriptor.integer_range = [
                    IntegerRange(from_value=int(spec.minimum), to_value=int(spec.maximum), step=1)
                ]
            elif isinstance(spec.default, float):
                descriptor.floating_point_range = [
                    FloatingPointRange(
                        from_value=float(spec.minimum), to_value=float(spec.maximum), step=0.0
                    )
                ]
        try:
            value = node.declare_parameter(spec.name, spec.default, descriptor).value
        except InvalidParameterValueException as error:
            raise ConfigError(f'parameter {spec.name}: {error}') from None
        except InvalidParameterTypeException:
            wrong = given.get(spec.name)
            raise ConfigError(
                f'parameter {spec.name} must be of type '
                f'{type(spec.default).__name__} (e.g. {spec.default!r}), got '
                f'{wrong!r} ({type(wrong).__name__})'
            ) from None
        if spec.choices and value not in spec.choices:
            raise ConfigError(
                f'parameter {spec.name} must be one of {", ".join(spec.choices)}, got {value!r}'
            )
        values[spec.name] = value
    return values


def _warn_unknown(node: Any, specs: list[ParameterSpec], given: dict[str, Any]) -> None:
    unknown = sorted(
        set(given)
        - {spec.name for spec in specs}
        - {name for name in given if name.startswith('qos_overrides.')}
    )
    if unknown:
        node.get_logger().warning(
            f'unknown parameter(s) ignored: {", ".join(unknown)} (a misspelt key in a params file?)'
        )


def markdown_table(specs: list[ParameterSpec]) -> str:
    """The docs/interfaces.md table of a node's parameters."""
    lines = ['| parameter | default | range | description |', '|---|---|---|---|']
    for spec in specs:
        if spec.choices:
            allowed = ' \\| '.join(spec.choices)
        elif spec.minimum is not None:
            allowed = f'{spec.minimum} .. {spec.maximum}'
        else:
            allowed = ''
        lines.append(f'| `{spec.name}` | `{spec.default!r}` | {allowed} | {spec.description} |')
    return '\n'.join(lines)
