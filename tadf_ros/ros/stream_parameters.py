"""The parameters every managed node of this package (``StreamNode``) declares, importable
without rclpy (``tadf-eval`` reads the deformation node's parameters)."""

from __future__ import annotations

from tadf_ros.ros.parameters import ParameterSpec

AUTOSTART = ParameterSpec(
    'lifecycle.autostart',
    True,
    'configure and activate the node at '
    'start (false: it waits unconfigured for a lifecycle manager)',
)
DIAGNOSTICS_PERIOD = ParameterSpec(
    'diagnostics_period_s', 1.0, 'period of /diagnostics (s)', 0.1, 60.0
)
