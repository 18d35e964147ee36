"""The one exception type of msg_adapters."""


class MessageConversionError(ValueError):
    """A message that cannot be converted: unknown encoding, inconsistent size, bad layout."""
