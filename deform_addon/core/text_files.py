"""Reading text files a token at a time, with the line of each token, and one-sentence errors naming the file.

Shared by the mesh formats (``mesh_io``) and the handle files (``handle_files``): the whole file is
split at once (no per-line Python loop), ``#`` comments are removed, and every problem is a
``ValueError`` with one sentence that names the file.
"""

import re
from contextlib import contextmanager
from pathlib import Path

import numpy as np

_LINE_BREAK = "\x01"  # stands for "\n" among the tokens; whitespace never splits it
_COMMENT = re.compile(r"#[^\n]*")


def reading_error(kind, path):
    """Return ``fail(detail) -> ValueError`` for problems in the file ``path`` holding ``kind``."""
    return lambda detail: ValueError(f"Cannot read {kind} '{path}': {detail.rstrip('.')}.")


@contextmanager
def errors_naming_file(kind, path):
    """Re-raise a ``ValueError`` or ``OSError`` from writing ``path`` as one ``ValueError`` naming it."""
    try:
        yield
    except OSError as error:
        raise ValueError(f"Cannot write {kind} '{path}': {_sentence_tail(error.strerror or str(error))}.") from None
    except ValueError as error:
        raise ValueError(f"Cannot write {kind} '{path}': {_sentence_tail(str(error))}.") from None


def _sentence_tail(message):
    """``message`` to follow a colon: no final full stop, first letter in lower case unless an acronym's."""
    message = message.rstrip(".")
    if len(message) > 1 and message[1].islower():
        return message[0].lower() + message[1:]
    return message


def read_file_bytes(path, kind):
    """Return the bytes of ``path``; a missing or unreadable file is a ``ValueError`` naming it."""
    fail = reading_error(kind, path)
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise fail("there is no such file") from None
    except IsADirectoryError:
        raise fail("it is a directory, not a file") from None
    except OSError as error:
        raise fail(_sentence_tail(error.strerror or str(error))) from None


def decode_text(data, fail):
    """Return ``data`` (bytes) as text with ``#`` comments removed; binary data is a ``ValueError``."""
    if b"\0" in data:
        raise fail("it holds binary data, not text")
    text = data.decode("utf-8", errors="replace").removeprefix("\ufeff")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return _COMMENT.sub("", text) if "#" in text else text


class TextLines:
    """The whitespace-separated tokens of a text, with the line each comes from.

    tokens: ``(k,)`` object array of str, every token in order; token_line: ``(k,)`` int, the 1-based
    line of each token. Per non-blank line (``L`` of them): ``first`` ``(L,)``, the index of its first
    token, ``width`` ``(L,)``, its number of tokens, and ``number`` ``(L,)``, its 1-based line number.
    """

    def __init__(self, text, fail):
        self.fail = fail
        pieces = np.array(text.replace("\n", f" {_LINE_BREAK} ").split(), dtype=object)
        is_break = pieces == _LINE_BREAK
        line_of_piece = np.cumsum(is_break) + 1
        self.tokens = pieces[~is_break]
        self.token_line = line_of_piece[~is_break]
        starts_line = np.ones(len(self.tokens), dtype=bool)
        starts_line[1:] = self.token_line[1:] != self.token_line[:-1]
        self.first = np.flatnonzero(starts_line)
        self.width = np.diff(np.append(self.first, len(self.tokens)))
        self.number = self.token_line[self.first]

    def __len__(self):
        """The number of non-blank lines."""
        return len(self.first)

    def numbers(self, index, dtype, expected):
        """Return ``tokens[index]`` as numbers of ``dtype`` (same shape as ``index``).

        expected: what a token should be, for the message, e.g. ``"a coordinate"``.
        """
        return parse_numbers(self.tokens[index], self.token_line[index], dtype, expected, self.fail)

    def columns(self, lines, n_columns, what):
        """Return the token indices ``(len(lines), n_columns)`` of the first columns of ``lines``.

        lines: ``(r,)`` int, indices of non-blank lines; each must have at least ``n_columns`` tokens.
        """
        short = self.width[lines] < n_columns
        if short.any():
            raise self.fail(f"line {self.number[lines[np.argmax(short)]]} has too few values for {what}")
        return self.first[lines][:, None] + np.arange(n_columns)

    def place(self, lines):
        """Return ``place(i) -> "line N"``, naming the i-th of ``lines`` (``(r,)`` int) in messages."""
        return lambda i: f"line {self.number[lines[i]]}"


def parse_numbers(strings, line_numbers, dtype, expected, fail, shown=None):
    """Return the object array of str ``strings`` as numbers of ``dtype``, same shape.

    line_numbers: the line of each string, same shape, for the message about the first bad one;
    shown: what to quote for each string in that message (``strings`` when None).
    """
    try:
        return strings.astype(dtype)
    except (ValueError, OverflowError):
        convert = int if np.issubdtype(dtype, np.integer) else float
        quoted = strings if shown is None else shown
        for string, line, original in zip(strings.ravel(), np.ravel(line_numbers), np.ravel(quoted), strict=True):
            try:
                convert(string)
            except (ValueError, OverflowError):
                raise fail(f"line {line} has {shown_token(original)} where {expected} is expected") from None
        raise fail(f"it has a value too large for {expected}") from None


def shown_token(token):
    """A token for a message: quoted, and cut short when it is long."""
    return repr(token if len(token) <= 24 else token[:24] + "...")
