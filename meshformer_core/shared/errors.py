"""Errors the user can fix.

`InputError` is what bad input raises anywhere in the core: the CLI turns it into one message,
exit code 2 and (with ``--progress jsonl``) an ``error`` event; no traceback. Anything else that
escapes is an internal failure (exit code 1).
"""


class InputError(Exception):
    """Bad input: `message` says what is wrong and where, `hint` how to fix it."""

    def __init__(self, message: str, hint: str = ""):
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message} ({self.hint})" if self.hint else self.message
