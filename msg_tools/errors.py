"""Errors of msg_tools: all ValueError subclasses whose text names the message, field, bag or topic."""

from __future__ import annotations


class MessageError(ValueError):
    """A message's fields are not what the conversion expects; the text names the field."""


class BagError(ValueError):
    """A bag cannot be written or read as asked; the text names the bag, topic or message."""


class MissingTopicError(BagError):
    """A topic the caller needs is not in the bag."""


class BagTruncatedError(BagError):
    """The .mcap file ends inside a record (an unfinished recording); earlier messages were read."""


class BagDamagedError(BagError):
    """The bag's bytes are not what was written (a CRC does not match); the text names the file and byte."""
