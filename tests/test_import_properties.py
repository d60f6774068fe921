"""Property tests (Hypothesis) of the importer's number reading and separator / decimal-mark
detection: a number written with either mark reads back exactly, nothing that float() would
misread is taken, and generated tables are split and read as they were written."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labrig.labtable import (WHITESPACE, TableOptions, detect_decimal, detect_delimiter,
                             parse_number, read_table)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
marks = st.sampled_from([".", ","])
SETTINGS = settings(max_examples=100, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(finite, marks)
def test_a_number_written_with_either_mark_reads_back_exactly(x, mark):
    text = repr(x).replace(".", mark)
    assert parse_number(text, mark) == (x, "")


@SETTINGS
@given(st.text(max_size=12), marks)
def test_any_text_is_a_finite_number_or_a_reason_never_an_exception(text, mark):
    x, problem = parse_number(text, mark)
    if x is None:
        assert problem
    else:
        assert problem == "" and math.isfinite(x)
        # only ASCII digits, signs, one mark and an exponent: what float() agrees on
        assert set(text.strip()) <= set("0123456789+-eE" + mark)
        assert x == float(text.strip().replace(mark, "."))


@SETTINGS
@given(st.integers(min_value=1, max_value=10**6), st.integers(min_value=1, max_value=5), marks)
def test_underscores_are_never_digit_separators(n, at, mark):
    digits = str(n) + "0"
    text = digits[:min(at, len(digits) - 1)] + "_" + digits[min(at, len(digits) - 1):]
    assert float(text) == float(digits)      # what Python itself would have read
    x, problem = parse_number(text, mark)
    assert x is None and "underscores" in problem


@SETTINGS
@given(st.integers(min_value=1, max_value=999), st.integers(min_value=0, max_value=999), marks)
def test_a_thousands_like_cell_is_never_read_with_the_other_mark(a, b, mark):
    text = f"{a}{mark}{b:03d}"
    other = "," if mark == "." else "."
    assert parse_number(text, other)[0] is None
    assert parse_number(text, mark)[0] == float(f"{a}.{b:03d}")


def _cells(rows: int, cols: int):
    return st.lists(st.lists(st.floats(min_value=-1e12, max_value=1e12), min_size=cols,
                             max_size=cols), min_size=rows, max_size=rows)


@st.composite
def tables(draw):
    cols = draw(st.integers(min_value=2, max_value=5))
    rows = draw(st.integers(min_value=1, max_value=6))
    sep = draw(st.sampled_from([",", ";", "\t", WHITESPACE]))
    mark = "." if sep == "," else draw(marks)
    values = draw(_cells(rows, cols))
    header = [f"Länge{i}" for i in range(cols)]   # non-ASCII: cp1252 is not UTF-8
    return sep, mark, header, values


def _write(sep, mark, header, values) -> list[str]:
    joiner = "  " if sep == WHITESPACE else sep
    return [joiner.join(header)] + [joiner.join(repr(v).replace(".", mark) for v in row)
                                    for row in values]


@SETTINGS
@given(tables())
def test_the_separator_of_a_generated_table_is_detected(table):
    sep, mark, header, values = table
    assert detect_delimiter(_write(sep, mark, header, values)) == sep


@SETTINGS
@given(tables())
def test_the_decimal_mark_detected_is_never_the_wrong_one(table):
    sep, mark, header, values = table
    lines = _write(sep, mark, header, values)
    cells = [(c, "x") for line in lines[1:]
             for c in (line.split() if sep == WHITESPACE else line.split(sep))]
    try:
        found = detect_decimal(cells, sep)
    except ValueError as exc:      # only '1,000'-like cells: refused, never guessed
        assert "could be" in str(exc)
        return
    assert found in (mark, None)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tables(), st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "cp1252"]))
def test_a_generated_file_reads_back_cell_for_cell(tmp_path_factory, table, encoding):
    sep, mark, header, values = table
    path = Path(tmp_path_factory.mktemp("t")) / "t.csv"
    path.write_bytes(("\r\n".join(["# generated", *_write(sep, mark, header, values)]) +
                      "\r\n").encode(encoding))
    opts = TableOptions(decimal=mark)   # integers-only or 1,000-only tables need the mark
    t = read_table(path, opts)
    assert t.header == header and t.read["delimiter"] == sep
    assert t.read["encoding"] == encoding
    assert [[t.number(c)[0] for c in row] for row in t.rows] == values


def test_hypothesis_is_the_installed_one():
    import hypothesis
    assert hypothesis.__version__ >= "6"


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.floats(min_value=-1e9, max_value=1e9), st.booleans()),
                min_size=1, max_size=8), marks)
def test_an_excel_sheet_of_numbers_and_number_texts_reads_back(tmp_path_factory, cells, mark):
    import openpyxl

    path = Path(tmp_path_factory.mktemp("x")) / "t.xlsx"
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(["Titel der Messung"])
    ws.append(["x", "y"])
    # a cell stored as a number, or as text written with the decimal mark
    for x, as_text in cells:
        ws.append([x, repr(x).replace(".", mark) if as_text else x])
    wb.save(path)
    t = read_table(path, TableOptions(header_row=2, decimal=mark))
    assert t.header == ["x", "y"]
    got = [[t.number(c)[0] for c in row] for row in t.rows]
    # openpyxl stores a number cell with Excel's 15-17 significant digits; text cells exactly
    assert [g[0] for g in got] == pytest.approx([x for x, _ in cells], rel=1e-15, abs=0)
    assert [g[1] for g in got] == pytest.approx([x for x, _ in cells], rel=1e-15, abs=0)
    assert all(g[1] == x for g, (x, as_text) in zip(got, cells) if as_text)
