"""The one error hierarchy of tadf_ros: what a user can cause and a command reports in a line.

Each class also derives from the builtin that describes it, so callers that expect a
``ValueError`` or ``OSError`` keep working. Anything that is not a ``TadfError`` is a bug and
keeps its traceback.
"""

from __future__ import annotations


class TadfError(Exception):
    """Base of every error a user's input, configuration or files can cause."""


class ConfigError(TadfError, ValueError):
    """A parameter, option or configuration value out of its range or inconsistent."""


class InputError(TadfError, ValueError):
    """A set of inputs that must be skipped; ``cause`` is a short counter key."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(detail)
        self.cause = cause


class SequenceError(TadfError, ValueError):
    """An EndoNeRF-format folder (or its ground truth) that cannot be read; names the file."""


class BagError(TadfError, OSError):
    """A rosbag2 that cannot be read, written or played."""


class CheckpointError(TadfError, OSError):
    """A checkpoint or weights file that is missing, corrupt or of another kind."""


class ExportError(TadfError, OSError):
    """A file output (a PLY mesh) that cannot be written: full disk, unwritable folder."""


class TrainingError(TadfError, ArithmeticError):
    """A training step that went wrong: a loss that is not finite."""


class CommandError(TadfError):
    """A command-line usage error that argparse cannot detect (printed as one line)."""
