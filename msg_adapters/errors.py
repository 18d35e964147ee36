"""The one exception type of msg_adapters, part of tadf_ros's error hierarchy."""

from tadf_ros.errors import TadfError


class MessageConversionError(TadfError, ValueError):
    """A message that cannot be converted: unknown encoding, inconsistent size, bad layout."""
