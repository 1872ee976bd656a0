"""The one reader of input files (``fv_sb3.inputs``): every problem an ``InputError`` naming the file, the line
(and column) and what was expected; declared options checked from their declarations."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from fv_sb3.inputs import InputError, check_declared, option, read_csv, read_json, read_yaml


@pytest.mark.parametrize("text, words", [
    ("a,b\n1,2\n3\n", ["line 3", "1 fields, the header has 2 (a row cut short)"]),
    ("a,b\n1,2,3\n", ["line 2", "3 fields, the header has 2 (a row too long)"]),
    ("b,c\n1,2\n", ["line 1", "lacks column(s) a", "the header must name a,b"]),
    ("a,b,a\n1,2,3\n", ["line 1", "a more than once"]),
    ("", ["is empty", "must name a,b"]),
    ("a,b\n", ["holds no rows after its header: give rows of numbers"]),
], ids=["short", "long", "missing-column", "repeated-column", "empty", "no-rows"])
def test_a_bad_csv_names_the_file_the_line_and_what_is_expected(tmp_path, text, words):
    path = tmp_path / "x.csv"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        read_csv(path, f"table {str(path)!r}", ("a", "b"), "rows of numbers")
    assert str(exc.value).startswith(f"table {str(path)!r}") and all(w in str(exc.value) for w in words), str(exc.value)


def test_a_csv_is_read_with_its_lines_comments_and_blank_lines_skipped(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("# a note\nb, a\n\n1, 2\n3,4\n")
    table = read_csv(path, "table", ("a", "b"), comments=True)
    assert table.header == ["b", "a"] and table.header_line == 2 and table.column("a") == 1
    assert table.rows == [(4, ["1", "2"]), (5, ["3", "4"])]


@pytest.mark.parametrize("reader, text, words", [
    (read_json, '{"a": 1,\n "b": }\n', ["line 2, column 7", "malformed JSON", "expected a result"]),
    (read_yaml, "a: [1, 2\n", ["line 2, column 1", "malformed YAML"]),
    (read_json, b"\xff{}", ["line 1", "not UTF-8"]),
])
def test_json_and_yaml_problems_name_the_line_and_column(tmp_path, reader, text, words):
    path = tmp_path / "x"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(InputError) as exc:
        reader(path, "result file") if reader is read_yaml else reader(path, "result file", "a result")
    assert all(w in str(exc.value) for w in words), str(exc.value)


@dataclass
class _Settings:
    n: int = option(1, "how many", check="int>=1")
    mode: str | None = option(None, "how", choices=("a", "b"), none="the default")
    on: bool = option(True, "whether", check="bool")


@pytest.mark.parametrize("changes, message", [
    ({"n": 0}, "n=0 is not allowed; allowed: an integer >= 1"),
    ({"n": True}, "n=True is not allowed; allowed: an integer >= 1"),
    ({"mode": "c"}, "mode='c' is not allowed; allowed: a, b or None (the default)"),
    ({"on": 1}, "on=1 is not allowed; allowed: True or False"),
])
def test_declared_options_are_checked_from_their_declarations(changes, message):
    check_declared(_Settings(mode="a"))
    check_declared(_Settings())  # None allowed where declared
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_declared(_Settings(**changes))
