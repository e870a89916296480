"""The error every refused message raises (kept apart so that every messaging module can use it)."""


class MessageError(ValueError):
    """A message that is malformed, of an unknown type, or breaks the protocol."""
