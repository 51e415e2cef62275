"""Errors that users see: each says what was wrong and what to do about it."""


class EntlError(RuntimeError):
    """A user-facing error; the CLI prints its message on one line, without a traceback."""


def check_choice(name: str, value, valid) -> None:
    """Raise ``ValueError`` naming the valid values when ``value`` is not one of them."""
    valid = list(valid)
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(map(str, valid))}")
