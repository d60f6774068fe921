"""``labrig import`` of files without a σ column: a stated standard uncertainty (``--sigma
FIELD=VALUE[UNIT]``) or the scatter of replicates (``--sigma FIELD=replicates``), recorded in
the run's ``source``; refusals through the CLI (exit 2, one line, nothing written)."""

from __future__ import annotations

import math
import statistics

import pytest

from labrig import store
from labrig.cli import main

DRIVE = ["--set", "frequency_hz=2500", "--set", "vpp_v=100", "--set", "offset_v=50"]
#: preload replicates, velocities in mm/s (hand-computed scatter below)
REPLICATED = ("F0 [N];dir;v [mm/s]\n"
              "1,0;1;0,10\n1,0;1;0,12\n1,0;1;0,14\n"
              "1,0;-1;-0,20\n1,0;-1;-0,26\n"
              "4,0;1;2,50\n4,0;1;2,56\n4,0;1;2,53\n")
MAP = ["--map", "F0=preload_n", "--map", "dir=direction", "--map", "v=velocity_m_s"]


def _import(src, out, *extra: str, kind: str = "preload") -> int:
    return main(["import", str(src), "--kind", kind, "--out", str(out), *DRIVE, *extra])


def _run(out):
    with store.open(out) as a:
        (run,) = a.runs
        return run.points, run.source


def _refused(capsys, code, out, *parts):
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("labrig: error: ") and err.count("\n") == 1, err
    for p in parts:
        assert p in err, (p, err)
    assert not out.exists()


def test_stated_sigma_with_a_unit(tmp_path, capsys):
    src = tmp_path / "v.csv"
    src.write_text("F0 [N],v [mm/s]\n1,0.1\n2,0.3\n")
    out = tmp_path / "lab.h5"
    assert _import(src, out, "--map", "F0=preload_n", "--map", "v=velocity_m_s",
                   "--sigma", "velocity_m_s=0.05mm/s") == 0
    printed = capsys.readouterr().out
    assert "velocity_sigma_m_s: stated for velocity_m_s: 0.05mm/s (5e-05 m/s)" in printed
    df, source = _run(out)
    assert df["velocity_sigma_m_s"].tolist() == pytest.approx([5e-5, 5e-5])
    assert source["sigma"]["velocity_sigma_m_s"] == {
        "method": "stated", "of": "velocity_m_s", "given": "0.05mm/s", "value_si": 5e-5,
        "unit": "m/s"}
    # the σ field's own name works too, in SI without a unit
    out2 = tmp_path / "lab2.h5"
    assert _import(src, out2, "--map", "F0=preload_n", "--map", "v=velocity_m_s",
                   "--sigma", "velocity_sigma_m_s=2e-5") == 0
    assert _run(out2)[0]["velocity_sigma_m_s"].tolist() == [2e-5, 2e-5]


def test_replicates_give_the_sample_standard_deviation_per_setting(tmp_path, capsys):
    src = tmp_path / "rep.csv"
    src.write_text(REPLICATED)
    out = tmp_path / "lab.h5"
    assert _import(src, out, *MAP, "--sigma", "velocity_m_s=replicates") == 0
    assert "replicates: sample standard deviation over 3 settings" in capsys.readouterr().out
    df, source = _run(out)
    # by hand: 0.10, 0.12, 0.14 -> s = 0.02 mm/s; -0.20, -0.26 -> s = 0.06/sqrt(2) mm/s;
    # 2.50, 2.56, 2.53 -> s = 0.03 mm/s
    expect = [2e-5] * 3 + [0.06 / math.sqrt(2) * 1e-3] * 2 + [3e-5] * 3
    assert df["velocity_sigma_m_s"].tolist() == pytest.approx(expect, rel=1e-9)
    assert df["velocity_m_s"].tolist() == pytest.approx(
        [1e-4, 1.2e-4, 1.4e-4, -2e-4, -2.6e-4, 2.5e-3, 2.56e-3, 2.53e-3])
    assert source["sigma"]["velocity_sigma_m_s"] == {
        "method": "replicates", "of": "velocity_m_s", "setting": ["preload_n", "direction"],
        "settings": 3, "points_per_setting": [2, 3], "ddof": 1}
    assert statistics.stdev([0.10, 0.12, 0.14]) == pytest.approx(0.02)  # the formula used


def test_replicates_in_a_spec_for_a_load_curve(tmp_path, capsys):
    (tmp_path / "mech.csv").write_text("F [mN];v [mm/s]\n0;2,5\n0;2,4\n100;1,9\n100;2,0\n")
    spec = tmp_path / "lab.toml"
    spec.write_text('[[file]]\npath = "mech.csv"\nkind = "mechanical"\n'
                    'set = { frequency_hz = 2500, vpp_v = 100, offset_v = 50, preload_n = 4 }\n'
                    'map = { F = "load_n", v = "velocity_m_s" }\n'
                    'sigma = { velocity_m_s = "replicates", load_n = "5 mN" }\n')
    out = tmp_path / "lab.h5"
    assert main(["import", "--spec", str(spec), "--out", str(out)]) == 0
    df, source = _run(out)
    assert df["load_n"].tolist() == [0.0, 0.0, 0.1, 0.1]
    assert df["velocity_sigma_m_s"].tolist() == pytest.approx([0.1e-3 / math.sqrt(2)] * 4)
    assert df["load_sigma_n"].tolist() == [5e-3] * 4
    assert source["sigma"]["load_sigma_n"]["method"] == "stated"
    assert source["sigma"]["velocity_sigma_m_s"]["setting"] == ["load_n"]


#: name -> (file text, options, message parts)
REFUSED = {
    "no sigma at all": ("F0,v\n1,0.1\n2,0.2\n", ["--map", "F0=preload_n", "--map",
                                                "v=velocity_m_s"],
                        ["velocity_sigma_m_s", "--sigma velocity_m_s=VALUE[UNIT]",
                         "--sigma velocity_m_s=replicates"]),
    "no replicates": ("F0,v\n1,0.1\n2,0.2\n", ["--map", "F0=preload_n", "--map",
                                              "v=velocity_m_s", "--sigma",
                                              "velocity_m_s=replicates"],
                      ["no setting (preload_n, direction) is repeated",
                       "--sigma velocity_m_s=VALUE[UNIT]"]),
    "a singleton": ("F0,v\n1,0.1\n1,0.12\n2,0.2\n", ["--map", "F0=preload_n", "--map",
                                                    "v=velocity_m_s", "--sigma",
                                                    "velocity_m_s=replicates"],
                    ["1 setting(s) have only one point", "preload_n = 2 N", "line 4"]),
    "identical replicates": ("F0,v\n1,0.1\n1,0.1\n", ["--map", "F0=preload_n", "--map",
                                                     "v=velocity_m_s", "--sigma",
                                                     "velocity_m_s=replicates"],
                             ["identical (scatter 0)", "lines 2, 3"]),
    "given twice": ("F0,v,dv\n1,0.1,0.01\n", ["--map", "F0=preload_n", "--map",
                                             "v=velocity_m_s", "--map", "dv=velocity_sigma_m_s",
                                             "--sigma", "velocity_m_s=0.01"],
                    ["also given by the file's column 'dv'", "give it once"]),
    "unknown field": ("F0,v\n1,0.1\n", ["--map", "F0=preload_n", "--map", "v=velocity_m_s",
                                       "--sigma", "speed=0.01"],
                      ["no σ field for 'speed'", "velocity_m_s"]),
    "not positive": ("F0,v\n1,0.1\n", ["--map", "F0=preload_n", "--map", "v=velocity_m_s",
                                      "--sigma", "velocity_m_s=0"], ["must be > 0"]),
    "wrong unit": ("F0,v\n1,0.1\n", ["--map", "F0=preload_n", "--map", "v=velocity_m_s",
                                    "--sigma", "velocity_m_s=0.05 N"],
                   ["unknown unit 'N'", "m/s"]),
    "a duplicated point without replicates": (
        "F0,v,dv\n1,0.1,0.01\n1,0.12,0.01\n", ["--map", "F0=preload_n", "--map",
                                              "v=velocity_m_s", "--map",
                                              "dv=velocity_sigma_m_s"],
        ["line 3", "duplicated point", "--sigma FIELD=replicates"]),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_sigma_refusals_through_the_cli(tmp_path, capsys, case):
    text, options, parts = REFUSED[case]
    src = tmp_path / "lab.csv"
    src.write_text(text)
    out = tmp_path / "lab.h5"
    _refused(capsys, _import(src, out, *options), out, str(src), *parts)
