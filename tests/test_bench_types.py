"""The typed reads of a parsed bench file and of stored JSON (issue 19: types follow the data):
each returns the value the file holds in its declared type and refuses any other type."""

from __future__ import annotations

from pathlib import Path

import pytest

from labrig.bench.config import parse_bench
from labrig.bench.registry import integer, number, numbers, text
from labrig.bench.stored import StoredBench
from labrig.store.jsonattr import from_json, object_from_json

SIM = Path(__file__).resolve().parents[1] / "data" / "benches" / "sim.toml"


def test_core_sections_are_typed_views_of_the_parsed_file():
    config = parse_bench(SIM.read_text(encoding="utf-8"), str(SIM))
    assert config.bench == config["bench"]
    assert config.bench["name"] == "simulated bench (default)"
    assert config.bench["seed"] == 2026 and config.bench["steps_per_cycle"] == 400
    assert config.operator["kind"] in ("auto", "terminal", "simulated", "served")
    assert isinstance(config.operator["control_timeout_s"], float)


def test_typed_reads_of_an_instrument_section():
    config = parse_bench(SIM.read_text(encoding="utf-8"), str(SIM))
    encoder, vibrometer = config["encoder"], config["vibrometer"]
    assert number(encoder, "resolution_m_per_count") == 5.0e-8
    assert integer(vibrometer, "velocity_channel") == 1
    assert text(encoder, "port") == "sim" and integer(encoder, "baudrate") == 230400
    with pytest.raises(TypeError, match="'port'"):
        number(encoder, "port")
    with pytest.raises(TypeError, match="'resolution_m_per_count'"):
        integer(encoder, "resolution_m_per_count")
    with pytest.raises(TypeError, match="'velocity_channel'"):
        text(vibrometer, "velocity_channel")
    with pytest.raises(TypeError):
        number({"on": True}, "on")        # a TOML boolean is never a number
    assert numbers({"a": 1, "b": 2.5}) == {"a": 1.0, "b": 2.5}


def test_stored_bench_value_of_a_key_without_default_is_a_key_error():
    part = StoredBench.parse('[bench]\nmotor = "table1"\n')
    assert part.value("bench", "motor") == "table1"
    with pytest.raises(KeyError, match="resolution_m_per_count"):
        part.value("encoder", "resolution_m_per_count")     # REQUIRED: no default
    with pytest.raises(KeyError, match="no_such_key"):
        part.value("bench", "no_such_key")


def test_object_from_json():
    assert object_from_json("", "parameters") == {}
    assert object_from_json("null", "parameters") == {}
    assert object_from_json('{"a": [1, 2.5, "x", null]}', "parameters") == \
        {"a": [1, 2.5, "x", None]}
    with pytest.raises(ValueError, match="parameters is list"):
        object_from_json("[1]", "parameters")
    assert from_json("") is None and from_json("3") == 3
