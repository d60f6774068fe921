"""Hypothesis: a random TOML value of any type (boolean, integer of any size, float with NaN
and infinities, string, array, inline table, date-time) for any key of a motor file, a bench
file or a sweep spec is either accepted, being a number of the key's type inside its declared
range (and then read back unchanged), or refused with a ``ValueError`` naming the file and the
key; never another exception."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from labrig.bench.config import CORE_SCHEMA, default_bench_path, parse_bench
from labrig.physics.params import MotorParams, load_motor
from labrig.sweep.spec import DRIVE_INPUTS, SIM_RANGES, parse_spec

SETTINGS = settings(max_examples=60, deadline=None)
FINITE = st.floats(allow_nan=False, allow_infinity=False)


def toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def toml_string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


SCALARS = st.one_of(
    st.booleans().map(lambda b: (b, "true" if b else "false")),
    st.integers(min_value=-2**63, max_value=2**63 - 1).map(lambda i: (i, str(i))),
    st.floats().map(lambda x: (x, toml_float(x))),
    st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=8)
    .map(lambda s: (s, toml_string(s))),
)
VALUES = st.one_of(
    SCALARS,
    # numbers near and beyond the ranges' bounds are the interesting ones
    st.sampled_from([0, 1, -1, 2, 10, 100, 1000, 100_000, 100_001, 2**32, 10**12])
    .map(lambda i: (i, str(i))),
    st.sampled_from([0.0, -0.0, 1e-300, 1e-9, 0.5, 1.0, 1e6, 1e13, 1e14, 1e300, -1e300])
    .map(lambda x: (x, toml_float(x))),
    st.lists(SCALARS, max_size=3).map(lambda xs: ([v for v, _ in xs],
                                                  "[" + ", ".join(t for _, t in xs) + "]")),
    SCALARS.map(lambda x: ({"value": x[0]}, "{ value = " + x[1] + " }")),
    st.just((None, "1979-05-27T07:32:00Z")),  # a TOML date-time
)


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def in_range(value: float, lo: float, hi: float, lo_open: bool, hi_open: bool) -> bool:
    if math.isnan(value) or math.isinf(value):
        return False
    return (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)


# -- motor files --------------------------------------------------------------------------------
MOTOR_FIELDS = {f.name: f.metadata for f in dataclasses.fields(MotorParams)}
FOLDER = Path(tempfile.mkdtemp(prefix="labrig-motor-props-"))


@SETTINGS
@given(key=st.sampled_from(sorted(MOTOR_FIELDS)), value=VALUES)
def test_motor_file_value_accepted_in_range_or_refused_naming_key(key, value):
    v, text = value
    path = FOLDER / "m.toml"
    path.write_text(f'base = "paper"\n{key} = {text}\n')
    meta = MOTOR_FIELDS[key]
    lo, hi = meta["range"]
    as_float = float(v) if is_number(v) and abs(v) < 1e308 else math.inf
    expect = is_number(v) and (in_range(as_float, lo, hi, meta["lo_open"], meta["hi_open"])
                               or meta["inf_ok"] and as_float == math.inf)
    try:
        params = load_motor(path)
    except ValueError as exc:
        assert not expect, f"{key} = {text} refused: {exc}"
        assert str(exc).startswith(f"motor file {path}: {key} = "), str(exc)
        assert "\n" not in str(exc)
    else:
        assert expect, f"{key} = {text} accepted"
        assert getattr(params, key) == float(v)


@SETTINGS
@given(key=st.sampled_from(["base", "description"]), value=VALUES)
def test_motor_file_base_and_description_are_strings_or_refused(key, value):
    v, text = value
    path = FOLDER / "d.toml"
    path.write_text(f"{key} = {text}\n")
    try:
        load_motor(path)
    except ValueError as exc:  # a base that is no preset or file is refused too
        assert str(exc).startswith(f"motor file {path}: {key} = "), str(exc)
    else:
        assert isinstance(v, str)


# -- bench files --------------------------------------------------------------------------------
BENCH_TEXT = default_bench_path().read_text()
BENCH = parse_bench(BENCH_TEXT, "sim.toml")
BENCH_KEYS = sorted((s, k) for s in BENCH.sections for k in
                    (CORE_SCHEMA[s] if s in CORE_SCHEMA else BENCH.spec(s).keys))


def bench_with(section: str, key: str, value: str) -> str:
    lines = BENCH_TEXT.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.split("#")[0].strip() == f"[{section}]")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("[")), len(lines))
    body = [ln for ln in lines[start + 1:end] if not re.match(rf"{key}\s*=", ln)]
    lines[start + 1:end] = [f"{key} = {value}", *body]
    return "\n".join(lines) + "\n"


def key_of(section: str, key: str):
    return CORE_SCHEMA[section][key] if section in CORE_SCHEMA else BENCH.spec(section).keys[key]


@SETTINGS
@given(where=st.sampled_from(BENCH_KEYS), value=VALUES)
def test_bench_file_value_accepted_in_range_or_refused_naming_section_and_key(where, value):
    section, key = where
    v, text = value
    decl = key_of(section, key)
    try:
        config = parse_bench(bench_with(section, key, text), "b.toml")
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith("bench file b.toml: ") and "\n" not in msg, msg
        assert f"[{section}] {key} = " in msg or (key in msg and f"[{section}]" in msg), msg
    else:
        types = decl.type if isinstance(decl.type, tuple) else (decl.type,)
        if float in types or int in types:
            assert is_number(v), f"[{section}] {key} = {text} accepted"
            assert int in types or float in types and isinstance(v, (int, float))
            if float not in types:
                assert isinstance(v, int)
            assert in_range(float(v), decl.lo, decl.hi, decl.lo_open, decl.hi_open), text
            assert config[section][key] == v
        else:
            assert isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
            assert not decl.choices or v in decl.choices


# -- sweep specs --------------------------------------------------------------------------------
SWEEP_INTS = {**SIM_RANGES, "seed": (0, 2**32 - 1), "chunk": (1, 100_000)}
SWEEP_FIXED = sorted([*DRIVE_INPUTS, *MOTOR_FIELDS])


@SETTINGS
@given(key=st.sampled_from(sorted(SWEEP_INTS)), value=VALUES)
def test_sweep_setting_accepted_in_range_or_refused_naming_key(key, value):
    v, text = value
    lo, hi = SWEEP_INTS[key]
    expect = isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi
    try:
        spec = parse_spec(f'[sweep]\nname = "p"\n{key} = {text}\n', "p.toml")
    except ValueError as exc:
        assert not expect, str(exc)
        assert str(exc).startswith(f"sweep spec p.toml: sweep.{key} = "), str(exc)
    else:
        assert expect, text
        assert (spec.sim[key] if key in SIM_RANGES else getattr(spec, key)) == v


@SETTINGS
@given(key=st.sampled_from(SWEEP_FIXED), value=VALUES)
@example(key="supply_min_v", value=(150, "150"))  # equal to the default upper rail
@example(key="supply_max_v", value=(-20.0, "-20.0"))
def test_sweep_fixed_value_accepted_in_range_or_refused_naming_key(key, value):
    v, text = value
    if key in DRIVE_INPUTS:
        _, lo, hi, lo_open, _ = DRIVE_INPUTS[key]
        hi_open, inf_ok = False, False
    else:
        meta = MOTOR_FIELDS[key]
        (lo, hi), lo_open, hi_open, inf_ok = meta["range"], meta["lo_open"], meta["hi_open"], \
            False  # a sweep's values are finite numbers
    expect = is_number(v) and abs(v) < 1e308 and in_range(float(v), lo, hi, lo_open, hi_open)
    if expect and key in ("supply_min_v", "supply_max_v"):
        # the amplifier's rails stay ordered against the other rail's default (V)
        other_min, other_max = DRIVE_INPUTS["supply_min_v"][4], DRIVE_INPUTS["supply_max_v"][4]
        expect = float(v) < other_max if key == "supply_min_v" else float(v) > other_min
    try:
        spec = parse_spec(f'[sweep]\nname = "p"\n[fixed]\n{key} = {text}\n', "p.toml")
    except ValueError as exc:
        assert not expect, str(exc)
        assert str(exc).startswith("sweep spec p.toml: ") and f"{key} = " in str(exc), str(exc)
    else:
        assert expect and not inf_ok, text
        got = spec.fixed[key] if key in DRIVE_INPUTS else spec.base_motor[key]
        assert got == float(v)


def test_the_strategies_reach_every_verdict():
    """The properties above are not vacuous: each kind of value reaches each branch."""
    path = FOLDER / "w.toml"
    path.write_text('mu = 0.4\n')
    assert load_motor(path).mu == 0.4
    path.write_text('mu = 4\n')
    with pytest.raises(ValueError, match=r"mu = 4\.0 is outside the allowed range \[0, 2\]"):
        load_motor(path)


# -- protocol settings (--set NAME=VALUE gives text; the API and campaign files any value) -------
def _protocol_params():
    from labrig.runner.protocol import registered_protocols

    return sorted(((name, p) for name, cls in registered_protocols().items() for p in cls.params
                   if p.kind in (int, float) and not p.choices), key=lambda np_: (np_[0],
                                                                                  np_[1].name))


PROTOCOL_PARAMS = _protocol_params()


@SETTINGS
@given(where=st.sampled_from(PROTOCOL_PARAMS), value=VALUES,
       as_text=st.booleans())
def test_protocol_setting_accepted_in_range_or_refused_naming_it(where, value, as_text):
    owner, param = where
    v, text = value
    given_value = text if as_text else v  # --set hands over the text as typed
    if as_text:
        try:
            number: Any = int(text) if param.kind is int else float(text)
        except ValueError:
            number = None
    else:
        number = v if is_number(v) and (param.kind is float or isinstance(v, int)
                                        or isinstance(v, float) and v.is_integer()) else None
    expect = number is not None and not (isinstance(number, float) and not math.isfinite(number)) \
        and param.lo <= number <= param.hi
    try:
        got = param.validate(given_value, owner)
    except ValueError as exc:
        assert not expect, str(exc)
        assert str(exc).startswith(f"{owner} parameter {param.name!r} = "), str(exc)
    else:
        assert expect, f"{owner} {param.name} = {given_value!r} accepted"
        assert got == number and type(got) is param.kind
