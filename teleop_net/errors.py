"""User-facing input errors: one line, naming what and where, exit status 2."""

from __future__ import annotations


class InputError(Exception):
    """Bad input from a user (file, flag, spec). ``str(err)`` is the one line to print.

    Parameters
    ----------
    where : str
        The file (with line when known) or flag the problem is in.
    what : str
        The field or item.
    why : str
        The reason.
    """

    exit_status = 2

    def __init__(self, where: str, what: str, why: str):
        self.where, self.what, self.why = where, what, why
        super().__init__(one_line(f"{where}: {what}: {why}"))


# What str.splitlines breaks at, and the other control characters: a user's value (a file
# name, a key) may hold any of them, and the message must stay one printable line.
_LINE_BREAKS = frozenset("\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029")


def one_line(text: str) -> str:
    """``text`` with line breaks and control characters written as escapes (``\\n``)."""
    if not any(c in _LINE_BREAKS or ord(c) < 32 or ord(c) == 127 for c in text):
        return text
    return "".join(c.encode("unicode_escape").decode("ascii")
                   if c in _LINE_BREAKS or ord(c) < 32 or ord(c) == 127 else c for c in text)
