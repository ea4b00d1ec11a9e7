"""The one error type for bad input at the project's boundaries.

Every reader (reports CSV, parameters TOML, manifests, recordings) raises
:class:`InputError`; the command line prints ``str(err)`` as one line and exits 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any

QUOTE_LIMIT = 80  # characters of a quoted value an error line shows
REASON_LIMIT = 400  # of a path or a reason (a forgotten quoted() cut short all the same)


def quoted(value: object, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)`` for an error line: one line, cut to about ``limit`` characters
    (a whole field can be megabytes) with the length it had."""
    return _cut(repr(value), limit)


def _cut(text: str, limit: int = QUOTE_LIMIT) -> str:
    if len(text) <= limit:
        return text
    return f"{text[: limit - 1]}… ({len(text)} characters)"


def _printable(text: str) -> str:
    """``text`` with control characters escaped: a newline in a name keeps the line one."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode() for c in text)


class InputError(ValueError):
    """Bad input, located: ``file:line: field: reason`` (parts that are unknown are left out)."""

    def __init__(
        self,
        path: str | Path | None,
        reason: str,
        *,
        line: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        self.reason = reason
        super().__init__(self._format())

    def __reduce__(self) -> tuple:  # rebuilt whole where a worker process raised it
        return _rebuild, (self.path, self.reason, self.line, self.field)

    def _format(self) -> str:
        where = _cut(_printable(self.path), REASON_LIMIT) if self.path else "<input>"
        if self.line is not None:
            where = f"{where}:{self.line}"
        field = _cut(_printable(self.field)) if self.field else None
        reason = _cut(self.reason, REASON_LIMIT)  # in case a value was quoted whole
        what = f"{field}: {reason}" if field else reason
        return f"{where}: {what}"


def _rebuild(path: str | None, reason: str, line: int | None, field: str | None) -> InputError:
    return InputError(path, reason, line=line, field=field)


def open_input(path: str | Path, mode: str = "rb", **kwargs: Any) -> IO[Any]:
    """``open(path, mode, **kwargs)`` of an input file, or :class:`InputError` saying why
    it cannot be opened."""
    try:
        return open(path, mode, **kwargs)  # the caller closes it
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror})") from None


def read_text(path: str | Path) -> str:
    """A UTF-8 text file's content, or :class:`InputError` saying why it cannot be read."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read ({err})") from None


def parse_toml(text: str, path: str | Path) -> dict:
    """A TOML text's tables, or :class:`InputError` with the line tomllib names."""
    import tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(
            path, f"not valid TOML ({err})", line=getattr(err, "lineno", None)
        ) from None
