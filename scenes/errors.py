"""One exception type for bad user input, naming the field and the value."""
from __future__ import annotations


class ConfigError(ValueError):
    """A scenario, optics or camera value is invalid.

    The message always names the offending field (dotted path) and value.
    """

    def __init__(self, field: str, value, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")


def require(cond: bool, field: str, value, reason: str) -> None:
    """Raise :class:`ConfigError` unless ``cond`` holds."""
    if not cond:
        raise ConfigError(field, value, reason)
