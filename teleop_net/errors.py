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


# What str.splitlines breaks at, and the other control characters, written as escapes: a
# user's value (a file name, a key) may hold any of them, and the message must stay one
# printable line.
_ESCAPES = {ord(c): c.encode("unicode_escape").decode("ascii")
            for c in [chr(i) for i in range(32)] + ["\x7f", "\x85", "\u2028", "\u2029"]}


def one_line(text: str) -> str:
    """``text`` with line breaks and control characters written as escapes (``\\n``)."""
    return text.translate(_ESCAPES)


def read_text_file(path) -> str:
    """The text of a user's input file (UTF-8, a BOM allowed); :class:`InputError` naming
    the file when it is missing, a folder, not UTF-8 or unreadable."""
    from pathlib import Path
    where = str(path)
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(where, "file", "no such file") from None
    except IsADirectoryError:
        raise InputError(where, "file", "is a directory, not a CSV file") from None
    except UnicodeDecodeError as e:
        raise InputError(where, "file", f"not UTF-8 text ({e.reason})") from None
    except OSError as e:
        raise InputError(where, "file", e.strerror or str(e)) from None
