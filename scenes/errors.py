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


def is_int(v) -> bool:
    """An integer, not a bool."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_real(v) -> bool:
    """A finite real number, not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")


def real_in(v, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
    """``(float(v), None)`` where ``v`` is a finite number in the interval, else
    ``(None, reason)``: the one rule (and wording) for a bounded number in a table."""
    ok = is_real(v) and (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi)
    if not ok:
        return None, (f"must be a number in {'(' if lo_open else '['}{lo}, {hi}"
                      f"{')' if hi_open else ']'}")
    return float(v), None


def require(cond: bool, field: str, value, reason: str) -> None:
    """Raise :class:`ConfigError` unless ``cond`` holds."""
    if not cond:
        raise ConfigError(field, value, reason)


class ConfigErrors(ConfigError):
    """Several invalid values found at once (a scenario file checked whole).

    ``errors`` lists each :class:`ConfigError`; the message names them all,
    separated by ``; ``, so that a user fixes a file in one pass.
    """

    def __init__(self, errors: list[ConfigError]):
        self.errors = list(errors)
        first = self.errors[0]
        ValueError.__init__(self, "; ".join(str(e) for e in self.errors))
        self.field, self.value, self.reason = first.field, first.value, first.reason

    def __str__(self) -> str:
        n = len(self.errors)
        body = "; ".join(str(e) for e in self.errors)
        return body if n == 1 else f"{n} errors: {body}"


def collect(errors: list[ConfigError], fn, *args, **kw):
    """``fn(*args, **kw)``, appending its ConfigError(s) to ``errors`` (then None)."""
    try:
        return fn(*args, **kw)
    except ConfigErrors as exc:
        errors.extend(exc.errors)
    except ConfigError as exc:
        errors.append(exc)
    return None


def raise_all(errors: list[ConfigError]) -> None:
    """Raise the errors collected so far: one as it is, several as ConfigErrors."""
    if len(errors) == 1:
        raise errors[0]
    if errors:
        raise ConfigErrors(errors)
