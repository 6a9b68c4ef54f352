"""Incremental reading of one array inside a large JSON object, e.g. the ``episodes`` of a Habitat dataset file.

``ObjectArrayReader`` reads a text stream in chunks and yields the items of the array under one top-level key,
one decoded item at a time, so a caller that needs the first N items reads only as far as the N-th. Items and
the other members' values are decoded by the standard library's ``json.JSONDecoder.raw_decode``; the object and
array punctuation around them is parsed here with the same rules and messages as ``json``'s own parser, so a
malformed file read to its end fails with the error ``json.load`` gives (``StreamJSONError``, whose text is a
``json.JSONDecodeError``'s: ``Expecting ',' delimiter: line 1 column 40 (char 39)``). Where ``json.load`` fails
with another exception the reader gives a ``StreamJSONError`` too, at the start of the value: nesting deeper than
Python's decoder recurses (``json.load``: ``RecursionError``) and, unless a ``parse_int`` handles it, an integer
with more digits than Python converts (``sys.get_int_max_str_digits``; ``json.load``: ``ValueError``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from json.decoder import WHITESPACE
from typing import Any, TextIO

CHUNK_CHARS = 1 << 18
"""Characters read from the stream at a time."""

_TRUNCATION_MARGIN = 16
"""A decode error (``tru|e``, ``"\\u00|e9"``) or a decoded number (``1.0|E+2``) this close to the end of the
buffer may be the chunk boundary, not the file's: read more and decode again."""


class StreamJSONError(ValueError):
    """Malformed JSON; the text is ``json.JSONDecodeError``'s (message, line, column, absolute char offset)."""

    def __init__(self, msg: str, lineno: int, colno: int, pos: int) -> None:
        super().__init__(f"{msg}: line {lineno} column {colno} (char {pos})")
        self.msg, self.lineno, self.colno, self.pos = msg, lineno, colno, pos


class ObjectArrayReader:
    """Reads ``stream`` (text holding one JSON value) and yields the items of the array under ``key``.

    ``items()`` yields them in order; the other members of the top-level object are decoded and dropped. After
    the last item it reads on to the end of the document (the rest must be valid JSON, as for ``json.load``);
    a caller that stops iterating early reads nothing further. ``found`` is then 'array' if the key held an
    array, 'other' if it held something else, None if the document has no such key or is not an object.
    ``on_read(chars)`` is called after every chunk read (a progress bar's update). ``parse_int`` decodes each
    integer literal's text, as ``json.JSONDecoder``'s does (default ``int``)."""

    def __init__(self, stream: TextIO, key: str, *, chunk_chars: int = CHUNK_CHARS,
                 on_read: Callable[[int], None] | None = None, parse_int: Callable[[str], Any] | None = None) -> None:
        self._stream, self._key, self._chunk, self._on_read = stream, key, chunk_chars, on_read
        self._decoder = json.JSONDecoder(parse_int=parse_int)
        self._buf = ""
        self._pos = 0  # next unread index of _buf
        self._offset = 0  # absolute char offset of _buf[0]
        self._lines = 0  # newlines before _buf[0]
        self._col0 = 0  # chars between the last newline before _buf[0] and _buf[0]
        self._eof = False
        self.found: str | None = None

    # ---------------------------------------------------------------------------------------- buffer
    def _fill(self) -> bool:
        """Read one more chunk (dropping what was consumed); False at the end of the stream, the buffer then
        unchanged (so an error's index still points into it)."""
        if self._eof:
            return False
        text = self._stream.read(max(self._chunk, len(self._buf)))  # doubling: a long value is re-decoded O(1) times
        if self._on_read is not None:
            self._on_read(len(text))
        if not text:
            self._eof = True
            return False
        if self._pos:
            done = self._buf[: self._pos]
            newlines = done.count("\n")
            self._col0 = len(done) - done.rfind("\n") - 1 if newlines else self._col0 + len(done)
            self._lines += newlines
            self._offset += self._pos
            self._buf, self._pos = self._buf[self._pos:], 0
        self._buf += text
        return True

    def _error(self, msg: str, pos: int) -> StreamJSONError:
        """``json.JSONDecodeError``'s text for index ``pos`` of the buffer."""
        before = self._buf.rfind("\n", 0, pos)
        colno = pos - before if before >= 0 else self._col0 + pos + 1
        return StreamJSONError(msg, self._lines + self._buf.count("\n", 0, pos) + 1, colno, self._offset + pos)

    def _peek(self) -> str:
        """The next character after whitespace ('' at the end), without consuming it."""
        while True:
            self._pos = WHITESPACE.match(self._buf, self._pos).end()
            if self._pos < len(self._buf) or not self._fill():
                return self._buf[self._pos: self._pos + 1]

    def _expect(self, allowed: str, msg: str) -> str:
        """Consume the next character after whitespace if it is one of ``allowed``, else ``msg`` at its place."""
        char = self._peek()
        if not char or char not in allowed:
            raise self._error(msg, self._pos)
        self._pos += 1
        return char

    def _value(self) -> Any:
        """Decode the JSON value at the current position (after whitespace), reading as much as it needs."""
        self._peek()
        while True:
            try:
                value, end = self._decoder.raw_decode(self._buf, self._pos)
            except json.JSONDecodeError as err:
                maybe_cut = err.msg.startswith("Unterminated string") or err.pos >= len(self._buf) - _TRUNCATION_MARGIN
                if maybe_cut and self._fill():
                    continue
                raise self._error(err.msg, err.pos) from None
            except RecursionError:  # the C scanner's depth guard: the value nests deeper, wherever the chunk ends
                raise self._error(f"Nesting too deep (Python's JSON decoder stops at about {sys.getrecursionlimit()} "
                                  "levels of arrays and objects)", self._pos) from None
            except ValueError as err:  # int() refused a literal: more digits than sys.get_int_max_str_digits()
                raise self._error(str(err).split(";")[0], self._pos) from None
            # A number near the buffer's end may go on in the next chunk ("1.0|E+2" decodes as 1.0).
            if end <= len(self._buf) - _TRUNCATION_MARGIN or not self._fill():
                self._pos = end
                return value

    # ---------------------------------------------------------------------------------------- grammar
    def items(self) -> Iterator[Any]:
        """The items of the array under ``key``, then (if iterated to the end) a check of the rest."""
        if self._peek() != "{":
            self._value()  # valid JSON that is not an object, or the decoder's error
            self._end()
            return
        self._pos += 1
        if self._peek() == "}":
            self._pos += 1
            self._end()
            return
        while True:
            if self._peek() != '"':
                raise self._error("Expecting property name enclosed in double quotes", self._pos)
            name = self._value()
            self._expect(":", "Expecting ':' delimiter")
            if name == self._key and self._peek() == "[":
                if self.found == "array":
                    raise self._error(f"the key {self._key!r} occurs twice", self._pos)
                self.found = "array"
                self._pos += 1
                yield from self._array()
            else:
                if name == self._key:
                    self.found = "other"
                self._value()
            if self._expect("},", "Expecting ',' delimiter") == "}":
                break
        self._end()

    def _array(self) -> Iterator[Any]:
        if self._peek() == "]":
            self._pos += 1
            return
        while True:
            yield self._value()
            if self._expect("],", "Expecting ',' delimiter") == "]":
                return

    def _end(self) -> None:
        if self._peek() != "":
            raise self._error("Extra data", self._pos)
