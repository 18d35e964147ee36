"""The one exception type of msg_adapters, part of tadf_ros's error hierarchy."""

from tadf_ros.errors import TadfError


class MessageConversionError(TadfError, ValueError):
    """A message that cannot be converted; ``cause`` names what is wrong in one word:
    'encoding' (unknown or unsupported), 'empty' (no pixels), 'short' (less data than its
    size needs) or 'layout' (a size, step or shape that does not add up)."""

    def __init__(self, message: str, cause: str = 'encoding') -> None:
        super().__init__(message)
        self.cause = cause
