"""The incremental reader of a JSON object's array (``mapless.task.json_stream``) against ``json.loads``: the same
items for valid documents and the same error text (message, line, column, char) for malformed ones, at every
chunk size down to one character, so chunk boundaries inside numbers, literals, strings and escapes are covered;
and an early stop reads no further than it needs."""

from __future__ import annotations

import io
import json
import random

import pytest

from mapless.task.json_stream import ObjectArrayReader, StreamJSONError

DOC = json.dumps({"meta": {"a": [1, 2.5e3, "x\u00e9\\n"], "b": None},
                  "episodes": [{"episode_id": str(i), "v": [i, -1.5, True, False, None], "s": 'q"\\u1234\u00e9'}
                               for i in range(4)],
                  "tail": 12345})
DOC_INDENTED = json.dumps({"episodes": [{"a": 1}, {"b": [2, 3]}], "n": -0.5e-3}, indent=2)
HAND_MADE = [
    "", " ", "[]", "[1,2]", "7", "{}", "{ }", '{"episodes": 3}', '{"episodes": []}', '{"episodes": [1,]}',
    '{"episodes": [1 2]}', '{"episodes": [1], }', '{"episodes" [1]}', '{"episodes": [1]} x', '{"episodes": [1]',
    '{"episodes": [', '{"episodes": ', '{"episodes"', '{"ep', "{", '{"a": tru}', '{"a": 123', '{"a": "\\u12"}',
    '{"a": "x\ny"}', '{"a": 1,}', "{'a': 1}", '{"episodes": [{"a": 1}]}\n\n  \n', '{"x": 1}',
    '\n\n{"episodes": [1,\n 2,\n x]}', '{"episodes": [1e400, -0, 1.0E+2]}', '{"episodes": [NaN, Infinity]}',
]
CHUNKS = (1, 2, 3, 7, 64, 1 << 18)


def reference(doc: str):
    """What ``json.loads`` makes of ``doc``: ('ok', items, found) or ('error', text)."""
    try:
        data = json.loads(doc)
    except json.JSONDecodeError as err:
        return ("error", str(err))
    if not isinstance(data, dict) or "episodes" not in data:
        return ("ok", [], None)
    items = data["episodes"]
    return ("ok", items, "array") if isinstance(items, list) else ("ok", [], "other")


def streamed(doc: str, chunk: int):
    reader = ObjectArrayReader(io.StringIO(doc), "episodes", chunk_chars=chunk)
    try:
        items = list(reader.items())
    except StreamJSONError as err:
        return ("error", str(err))
    return ("ok", items, reader.found)


def mutations(seed: int, count: int) -> list[str]:
    """Valid documents cut short, with a character dropped, or with a stray character inserted."""
    rng = random.Random(seed)
    out = []
    for _ in range(count):
        doc = rng.choice([DOC, DOC_INDENTED])
        k = rng.randrange(len(doc))
        kind = rng.randrange(3)
        if kind == 0:
            out.append(doc[:k])
        elif kind == 1:
            out.append(doc[:k] + doc[k + 1:])
        else:
            out.append(doc[:k] + rng.choice(',:[]{}"x1 \n\\') + doc[k:])
    return out


@pytest.mark.parametrize("doc", [DOC, DOC_INDENTED, *HAND_MADE, *mutations(0, 150)])
def test_reader_gives_json_loads_items_and_errors_at_every_chunk_size(doc):
    expected = reference(doc)
    for chunk in CHUNKS:
        assert streamed(doc, chunk) == expected, (chunk, doc[:120])


def test_malformed_documents_are_covered():
    """The cases above include errors of each kind json raises, so the comparison is not vacuous."""
    docs = [DOC, DOC_INDENTED, *HAND_MADE, *mutations(0, 150)]
    messages = {reference(d)[1].rsplit(": line ", 1)[0] for d in docs if reference(d)[0] == "error"}
    assert {"Expecting value", "Expecting ',' delimiter", "Expecting ':' delimiter", "Extra data",
            "Expecting property name enclosed in double quotes", "Unterminated string starting at"} <= messages


def test_stopping_early_reads_only_the_first_chunks():
    head = '{"episodes": [' + ", ".join(json.dumps({"i": i, "pad": "x" * 100}) for i in range(10_000))
    stream = io.StringIO(head + ", oops]}")  # malformed far past the first item
    reader = ObjectArrayReader(stream, "episodes", chunk_chars=4096)
    items = reader.items()
    assert [next(items)["i"] for _ in range(3)] == [0, 1, 2]
    assert stream.tell() <= 2 * 4096
    with pytest.raises(StreamJSONError, match="Expecting value"):
        list(items)  # reading on finds the error json.loads reports


def test_a_repeated_array_key_is_an_error():
    with pytest.raises(StreamJSONError, match="twice"):
        list(ObjectArrayReader(io.StringIO('{"episodes": [1], "episodes": [2]}'), "episodes").items())
