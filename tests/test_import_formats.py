"""``labrig import`` of files as labs write them: separator, decimal mark and encoding detected
and reported, comment lines, a units row, a title block (``--header-row``), Excel sheets; and
every ambiguous or unreadable file refused through the CLI with one ``labrig: error:`` line,
exit 2 and nothing written."""

from __future__ import annotations

import hashlib
from pathlib import Path

import openpyxl
import pytest

from labrig import store
from labrig.cli import main

#: the way a German-locale Excel writes a CSV ("CSV (Trennzeichen-getrennt)"): cp1252, ';',
#: decimal commas, CRLF, two comment lines, a units row with the micro sign (0xB5)
GERMAN = (b"# Messreihe Vorspannkraft, Ger\xe4t: Kraftmessdose 0,1 N\r\n"
          b"# f = 2,5 kHz; Upp = 100 V; Offset 50 V\r\n"
          b"Vorspannkraft;Geschwindigkeit;Unsicherheit;Bemerkung\r\n"
          b"[N];[\xb5m/s];[\xb5m/s];\r\n"
          b"1,5;120,5;30,0;\r\n"
          b"4,0;2710,0;90,0;Rauschen st\xe4rker\r\n"
          b"9,0;550,25;50,0;\r\n")
GERMAN_MAP = ["--map", "Vorspannkraft=preload_n", "--map", "Geschwindigkeit=velocity_m_s",
              "--map", "Unsicherheit=velocity_sigma_m_s"]
DRIVE = ["--set", "frequency_hz=2500", "--set", "vpp_v=100", "--set", "offset_v=50"]
PRE_MAP = ["--map", "F0=preload_n", "--map", "v=velocity_m_s", "--map", "dv=velocity_sigma_m_s"]


def _import(src: Path, out: Path, *extra: str) -> int:
    return main(["import", str(src), "--kind", "preload", "--out", str(out), *DRIVE, *extra])


def _points(out: Path, name: str = "run-0001"):
    with store.open(out) as a:
        run = a.run(name)
        return run.points, run.source


def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.exists() else None


def _one_error_line(capsys, code: int, *parts: str) -> str:
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, err
    assert err.startswith("labrig: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for p in parts:
        assert p in err, (p, err)
    return err


def test_german_excel_csv_is_detected_reported_and_read_in_si(tmp_path, capsys):
    src = tmp_path / "messung.csv"
    src.write_bytes(GERMAN)
    out = tmp_path / "lab.h5"
    assert _import(src, out, *GERMAN_MAP) == 0
    printed = capsys.readouterr().out
    for part in ("cp1252", "separator ';' (detected)", "decimal ',' (detected)", "header line 3",
                 "units line 4"):
        assert part in printed, (part, printed)
    df, source = _points(out)
    # hand-computed from the bytes: 1,5 N; 120,5 µm/s = 1.205e-4 m/s; 30,0 µm/s = 3e-5 m/s
    assert df["preload_n"].tolist() == [1.5, 4.0, 9.0]
    assert df["velocity_m_s"].tolist() == pytest.approx([1.205e-4, 2.71e-3, 5.5025e-4])
    assert df["velocity_sigma_m_s"].tolist() == pytest.approx([3e-5, 9e-5, 5e-5])
    read = source["read"]
    assert (read["encoding"], read["delimiter"], read["decimal"]) == ("cp1252", ";", ",")
    assert (read["header_line"], read["units_line"]) == (3, 4)
    assert source["units"]["Geschwindigkeit"] == "µm/s"
    assert source["lines"] == [5, 7]
    assert source["ignored_columns"] == ["Bemerkung"]
    assert source["sigma"]["velocity_sigma_m_s"] == {"method": "column", "of": "velocity_m_s",
                                                     "column": "Unsicherheit"}


def test_the_same_file_with_the_options_given(tmp_path, capsys):
    src = tmp_path / "messung.txt"
    src.write_bytes(GERMAN)
    out = tmp_path / "lab.h5"
    assert _import(src, out, *GERMAN_MAP, "--delimiter", ";", "--decimal", ",", "--encoding",
                   "latin-1") == 0
    df, source = _points(out)
    assert df["velocity_m_s"].tolist() == pytest.approx([1.205e-4, 2.71e-3, 5.5025e-4])
    assert source["read"]["encoding_from"] == source["read"]["delimiter_from"] == "option"


@pytest.mark.parametrize("encoding, expect", [("utf-8", "utf-8"), ("utf-8-sig", "utf-8-sig"),
                                              ("utf-16", "utf-16"), ("cp1252", "cp1252")])
def test_encodings_are_detected(tmp_path, capsys, encoding, expect):
    text = "F0\tv [µm/s]\tdv [µm/s]\r\n1.0\t250.0\t10.0\r\n2.0\t1500.0\t20.0\r\n"
    src = tmp_path / "lab.tsv"
    src.write_bytes(text.encode(encoding))
    out = tmp_path / "lab.h5"
    assert _import(src, out, *PRE_MAP) == 0
    df, source = _points(out)
    assert source["read"]["encoding"] == expect
    assert source["read"]["delimiter"] == "\t" and source["read"]["decimal"] == "."
    assert df["velocity_m_s"].tolist() == pytest.approx([2.5e-4, 1.5e-3])


@pytest.mark.parametrize("sep, decimal", [(",", "."), (";", ","), ("\t", ","), ("   ", ".")])
def test_separators_and_decimal_marks_are_detected(tmp_path, capsys, sep, decimal):
    rows = [["F0", "v", "dv"], ["1.25", "0.5", "0.01"], ["2.5", "0.75", "0.02"]]
    text = "\n".join(sep.join(c.replace(".", decimal) for c in r) for r in rows) + "\n"
    src = tmp_path / "lab.dat"
    src.write_text(text, encoding="utf-8")
    out = tmp_path / "lab.h5"
    assert _import(src, out, *PRE_MAP) == 0
    df, source = _points(out)
    assert df["preload_n"].tolist() == [1.25, 2.5]
    assert df["velocity_m_s"].tolist() == [0.5, 0.75]
    assert source["read"]["decimal"] == decimal
    assert source["read"]["delimiter"] == ("whitespace" if sep == "   " else sep)


def test_units_row_forms_and_title_block(tmp_path, capsys):
    src = tmp_path / "lab.csv"
    src.write_text("Messung 12 am Motor P3\n\nF0,v,dv\n(N),mm/s,[mm/s]\n1,2.5,0.1\n2,3.0,0.1\n")
    out = tmp_path / "lab.h5"
    code = _import(src, out, *PRE_MAP)
    _one_error_line(capsys, code, str(src), "line 1", "title above the header",
                    "--header-row 3")
    assert not out.exists()
    assert _import(src, out, *PRE_MAP, "--header-row", "3") == 0
    df, source = _points(out)
    assert df["velocity_m_s"].tolist() == pytest.approx([2.5e-3, 3.0e-3])
    assert source["units"] == {"F0": "N", "v": "mm/s", "dv": "mm/s"}
    out2 = tmp_path / "lab2.h5"
    assert _import(src, out2, *PRE_MAP, "--skip-rows", "2") == 0
    assert _points(out2)[0]["velocity_m_s"].tolist() == pytest.approx([2.5e-3, 3.0e-3])


def test_another_comment_character(tmp_path, capsys):
    src = tmp_path / "lab.csv"
    src.write_text("% exported by LabVIEW\nF0,v,dv\n1,2.5,0.1\n# not a comment here\n")
    out = tmp_path / "lab.h5"
    code = _import(src, out, *PRE_MAP)
    _one_error_line(capsys, code, str(src), "line 1")
    code = _import(src, out, *PRE_MAP, "--comment", "%")
    _one_error_line(capsys, code, str(src), "line 4", "field(s)")
    src.write_text("% exported by LabVIEW\nF0,v,dv\n1,2.5,0.1\n")
    assert _import(src, out, *PRE_MAP, "--comment", "%") == 0


def _book(path: Path, sheets: dict[str, list[list[object]]]) -> None:
    wb = openpyxl.Workbook()
    wb.remove(wb.active)
    for name, rows in sheets.items():
        ws = wb.create_sheet(name)
        for row in rows:
            ws.append(row)
    wb.save(path)


def test_excel_title_block_units_row_and_sheet_by_number(tmp_path, capsys):
    src = tmp_path / "lab.xlsx"
    _book(src, {"Notizen": [["nothing here"]],
                "Messung": [["Messung vom 3. Mai, Motor P3"], [None], ["F0", "v", "dv"],
                            ["[N]", "[mm/s]", "[mm/s]"], [1.0, 2.5, 0.1], [2.0, "3,25", 0.1]]})
    out = tmp_path / "lab.h5"
    code = _import(src, out, *PRE_MAP, "--sheet", "2")
    _one_error_line(capsys, code, str(src), "row 1", "title above the header", "--header-row 3")
    _book(tmp_path / "two.xlsx", {"s": [["Messung"], ["Datum", "3.5.2024"], ["F0", "v", "dv"],
                                        [1.0, 2.5, 0.1], [2.0, 2.7, 0.1]]})
    code = _import(tmp_path / "two.xlsx", out, *PRE_MAP)
    _one_error_line(capsys, code, "row 1", "most rows have 3", "--header-row 3")
    code = _import(src, out, *PRE_MAP, "--sheet", "3")
    _one_error_line(capsys, code, str(src), "no sheet '3'", "1 'Notizen'", "2 'Messung'")
    assert not out.exists()
    assert _import(src, out, *PRE_MAP, "--sheet", "2", "--header-row", "3") == 0
    df, source = _points(out)
    # a text cell with a decimal comma in an otherwise numeric sheet
    assert df["velocity_m_s"].tolist() == pytest.approx([2.5e-3, 3.25e-3])
    assert source["sheet"] == "Messung" and source["read"]["units_line"] == 4


def test_excel_boolean_and_duplicated_header_are_refused(tmp_path, capsys):
    src = tmp_path / "lab.xlsx"
    _book(src, {"s": [["F0", "v", "dv"], [1.0, True, 0.1]]})
    out = tmp_path / "lab.h5"
    code = _import(src, out, *PRE_MAP)
    _one_error_line(capsys, code, str(src), "row 2", "column 'v' (B)", "boolean")
    _book(src, {"s": [["F0", "v", "v", "dv"], [1.0, 2.0, 3.0, 0.1]]})
    code = _import(src, out, *PRE_MAP)
    _one_error_line(capsys, code, str(src), "column B and column C", "same header 'v'")
    assert not out.exists()


#: name -> (file bytes, suffix, options, message parts): every one refused, nothing written
REFUSED = {
    "duplicated header": (b"F0,v,v,dv\n1,2,3,0.1\n", ".csv", PRE_MAP,
                          ["line 1", "column 2 and column 3", "same header 'v'"]),
    "underscore digits": (b"F0,v,dv\n1_0,2,0.1\n", ".csv", PRE_MAP,
                          ["line 2", "column 'F0'", "'1_0'", "underscores"]),
    "thousands or decimal": (b"F0;v;dv\n1,000;2;1\n2;3;1\n", ".csv", PRE_MAP,
                             ["line 2", "column 'F0'", "'1,000' could be 1000", "--decimal"]),
    "thousands with a known decimal comma": (b"F0;v;dv\n1.000;2,5;0,1\n", ".csv", PRE_MAP,
                                             ["line 2", "'1.000'", "thousands separator"]),
    "both marks in a cell": (b"F0;v;dv\n1.000,5;2,5;0,1\n", ".csv", PRE_MAP,
                             ["line 2", "'1.000,5'", "thousands separator"]),
    "mixed decimal marks": (b"F0;v;dv\n1,5;2.5;0.1\n", ".csv", PRE_MAP,
                            ["line 2", "'1,5' has a decimal comma", "decimal point"]),
    "boolean true": (b"F0,v,dv\n1,true,0.1\n", ".csv", PRE_MAP,
                     ["line 2", "column 'v'", "'true' is a boolean"]),
    "boolean WAHR": (b"F0;v;dv\n1;WAHR;0,1\n", ".csv", PRE_MAP,
                     ["line 2", "column 'v'", "'WAHR' is a boolean"]),
    "non-numeric x": (b"F0,v,dv\n1,0.5,0.1\n2,x,0.1\n", ".csv", PRE_MAP,
                      ["line 3", "column 'v' (field velocity_m_s)", "'x' is not a number"]),
    "wrong delimiter": (GERMAN, ".csv", [*GERMAN_MAP, "--delimiter", ","],
                        ["line 5", "looks like ';'-separated with decimal commas",
                         "try --delimiter ';' --decimal ','"]),
    "wrong decimal": (GERMAN, ".csv", [*GERMAN_MAP, "--decimal", "."],
                      ["line 5", "'1,5' has a decimal comma", "try --decimal ','"]),
    "wrong encoding": (GERMAN, ".csv", [*GERMAN_MAP, "--encoding", "utf-8"],
                       ["line 1", "byte 0xe4 is not valid utf-8", "try --encoding cp1252"]),
    "UTF-16 without BOM": ("F0,v,dv\n1,2,0.1\n".encode("utf-16-le"), ".csv", PRE_MAP,
                           ["NUL bytes", "--encoding utf-16-le"]),
    "ambiguous separator": (b"a,b;c,d\n1,2;3,4\n", ".csv", PRE_MAP,
                            ["can't tell the separator", "';' and ','", "--delimiter"]),
    "units conflict": (b"F0 [N],v [mm/s],dv\n[N],[m/s],[mm/s]\n1,2,0.1\n", ".csv", PRE_MAP,
                       ["column 'v [mm/s]'", "header says unit 'mm/s'", "'m/s'"]),
    "unknown unit in units row": (b"F0,v,dv\n[N],[mm/min],[mm/s]\n1,2,0.1\n", ".csv", PRE_MAP,
                                  ["column 'v'", "unknown unit 'mm/min'", "units line 2"]),
    "header row and skip rows": (b"F0,v,dv\n1,2,0.1\n", ".csv",
                                 [*PRE_MAP, "--header-row", "1", "--skip-rows", "1"],
                                 ["not both"]),
    "bad delimiter option": (b"F0,v,dv\n1,2,0.1\n", ".csv", [*PRE_MAP, "--delimiter", "|"],
                             ["--delimiter '|'", "allowed"]),
    "no header": (b"1,2.5,0.1\n2,2.7,0.1\n", ".csv", PRE_MAP,
                  ["line 1", "the header is numbers", "a header row"]),
    "comment is the separator": (b"F0;v;dv\n1;2;3\n", ".csv", [*PRE_MAP, "--comment", ";"],
                                 ["comment character ';' is also the separator"]),
    "old xls": (b"\xd0\xcf\x11\xe0", ".xls", PRE_MAP, [".xls is not read", ".xlsx"]),
    "extra field": (b"F0,v,dv\n1,2,0.1\n2,3,0.1,7\n", ".csv", [*PRE_MAP, "--delimiter", ","],
                    ["line 3"]),
}


#: refused options (named in the message instead of the file)
OPTION_CASES = {"header row and skip rows", "bad delimiter option"}


@pytest.mark.parametrize("case", list(REFUSED))
def test_refused_through_the_cli_and_nothing_written(tmp_path, capsys, case):
    content, suffix, options, parts = REFUSED[case]
    src = tmp_path / f"lab{suffix}"
    src.write_bytes(content)
    if case not in OPTION_CASES:
        parts = [str(src), *parts]
    new = tmp_path / "new.h5"
    code = _import(src, new, *options)
    _one_error_line(capsys, code, *parts)
    assert not new.exists()
    good = tmp_path / "good.csv"
    good.write_bytes(b"F0,v,dv\n1,2,0.1\n")
    existing = tmp_path / "existing.h5"
    assert _import(good, existing, *PRE_MAP) == 0
    capsys.readouterr()
    before = _digest(existing)
    code = _import(src, existing, *options)
    _one_error_line(capsys, code, *parts)
    assert _digest(existing) == before


def test_spec_file_reading_keys(tmp_path, capsys):
    (tmp_path / "messung.csv").write_bytes(GERMAN.replace(b"# ", b"% "))
    spec = tmp_path / "lab.toml"
    spec.write_text('delimiter = ";"\ndecimal = ","\nencoding = "cp1252"\ncomment = "%"\n'
                    '[set]\nfrequency_hz = "2.5 kHz"\nvpp_v = 100\noffset_v = 50\n'
                    '[[file]]\npath = "messung.csv"\nkind = "preload"\nheader-row = 3\n'
                    'map = { Vorspannkraft = "preload_n", Geschwindigkeit = "velocity_m_s", '
                    'Unsicherheit = "velocity_sigma_m_s" }\n', encoding="utf-8")
    out = tmp_path / "lab.h5"
    assert main(["import", "--spec", str(spec), "--out", str(out)]) == 0
    df, source = _points(out)
    assert df["preload_n"].tolist() == [1.5, 4.0, 9.0]
    assert source["read"]["comment"] == "%" and source["read"]["header_line"] == 3
    assert source["read"]["decimal_from"] == "option"
    spec.write_text(spec.read_text("utf-8").replace('decimal = ","', 'decimal = 1'), "utf-8")
    code = main(["import", "--spec", str(spec), "--out", str(tmp_path / "x.h5")])
    _one_error_line(capsys, code, str(spec), "decimal = 1", "text")
    code = main(["import", "--spec", str(spec), "--out", str(tmp_path / "x.h5"),
                 "--delimiter", ";"])
    _one_error_line(capsys, code, "--spec", "in the spec file")
    assert not (tmp_path / "x.h5").exists()
