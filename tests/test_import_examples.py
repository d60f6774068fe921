"""The shipped hand-made data set (``data/examples/``, installed as ``labrig.data``): written as
a German-locale lab writes it, and imported by one command into the SI points its text says."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from labrig import store
from labrig.cli import main

EXAMPLES = Path(str(resources.files("labrig.data") / "examples"))


def test_the_files_are_written_as_a_german_locale_lab_writes_them():
    pre = (EXAMPLES / "preload-fig18.csv").read_bytes()
    load = (EXAMPLES / "load-fig20.csv").read_bytes()
    for raw in (pre, load):
        lines = raw.split(b"\r\n")
        assert lines[0].startswith(b"# ") and lines[1].startswith(b"# ")  # two comment lines
        assert lines[3].startswith(b"[N];[")                              # a units row
        assert b";" in lines[4] and b"," in lines[4]                      # ';' and 0,5
        raw.decode("cp1252")
        with pytest.raises(UnicodeDecodeError):
            raw.decode("utf-8")                                           # not UTF-8
    assert b"Ger\xe4t" in pre and b"[\xb5m/s]" in load                   # ä and µ in cp1252


def test_one_command_imports_both_into_the_expected_si_points(tmp_path, capsys):
    out = tmp_path / "lab.h5"
    assert main(["import", "--spec", str(EXAMPLES / "import.toml"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("separator ';' (detected), decimal ',' (detected)") == 2
    with store.open(out) as a:
        pre, mech = a.runs
        assert (pre.protocol, mech.protocol) == ("preload", "mechanical")
        p, m = pre.points, mech.points
        assert pre.parameters["vpp_v"] == 100.0 and mech.parameters["preload_n"] == 4.0
        assert mech.source["sigma"]["velocity_sigma_m_s"]["method"] == "stated"
        assert pre.source["sigma"]["velocity_sigma_m_s"]["method"] == "column"
    # preload-fig18.csv, line 5: "1,0;1,02;0,08;0,03" in N, N, mm/s, mm/s
    first = p.iloc[0]
    assert (first["preload_target_n"], first["preload_n"]) == (1.0, 1.02)
    assert (first["velocity_m_s"], first["velocity_sigma_m_s"]) == pytest.approx((8e-5, 3e-5))
    assert first["frequency_hz"] == 2500.0 and first["direction"] == 1.0
    assert len(p) == 12 and p["preload_target_n"].tolist() == [float(i) for i in range(1, 13)]
    # the Fig. 18 shape: peak 2,71 mm/s at 4 N, 1,21 at 7 N, 0,55 at 9 N, 0,01 at 12 N
    at = dict(zip(p["preload_target_n"], p["velocity_m_s"]))
    assert (at[4.0], at[7.0], at[9.0], at[12.0]) == pytest.approx((2.71e-3, 1.21e-3,
                                                                   5.5e-4, 1e-5))
    assert max(at, key=at.get) == 4.0
    # load-fig20.csv, line 5: "0,00;2512,4" in N, µm/s; σ stated 0.05 mm/s in the spec
    assert (m.iloc[0]["load_n"], m.iloc[0]["velocity_m_s"]) == pytest.approx((0.0, 2.5124e-3))
    assert (m.iloc[-1]["load_n"], m.iloc[-1]["velocity_m_s"]) == pytest.approx((0.5, 1.82e-5))
    assert m["velocity_sigma_m_s"].tolist() == pytest.approx([5e-5] * 11)
    assert m["preload_n"].tolist() == [4.0] * 11
    assert m["velocity_m_s"].is_monotonic_decreasing
