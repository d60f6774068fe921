"""A run's settings snapshot: every connected instrument's declared settings as read back from
it, stored with the run (as QCoDeS' station snapshot and Bluesky's ``read_configuration``).

One checksummed JSON attribute per session of the run: ``settings_snapshot`` for the session
that created it, ``settings_snapshot.2``, ``.3``, ... for resumed sessions (layout:
``docs/archive-layout.md``, "Settings snapshot"). A snapshot is::

    {"format": "labrig-settings-snapshot", "version": 1, "session": 1, "point": 0,
     "taken_utc": "...", "bench_time_s": 12.5,
     "instruments": {"generator": {"section": "generator", "model": "keysight_33522b",
                                   "instrument": "Keysight 33522B", "identity": "...",
                                   "resource": "loopback://33522B",
                                   "settings": {"ch[1].frequency_hz": {"value": 2500.0,
                                                                       "unit": "Hz"},
                                                "ch[1].load_ohm": {"error": "...",
                                                                   "unit": "ohm"}}}},
     "sha256": "<hex>"}

``sha256`` is the SHA-256 of the UTF-8 JSON of everything else (keys sorted, no spaces), so a
flipped byte is found by ``labrig check``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from typing import TypedDict, cast

import h5py

from labrig.store import layout
from labrig.store.damage import READ_ERRORS, fail
from labrig.store.faults import write_step
from labrig.store.jsonattr import JSONScalar, check_text

__all__ = ["SettingReading", "InstrumentSettings", "SettingsSnapshot", "seal", "unseal", "write",
           "read", "attr_name", "attr_names", "value_text", "entries", "rows", "diff"]


class SettingReading(TypedDict, total=False):
    """One setting as read back: its ``value`` or, when the read failed, the ``error`` text;
    always its ``unit``."""

    value: JSONScalar
    error: str
    unit: str


class InstrumentSettings(TypedDict, total=False):
    """One instrument of a snapshot: where it sits on the bench and its settings by name
    (``ch[1].frequency_hz``); ``error`` when they could not be read."""

    section: str
    model: str
    instrument: str
    identity: str
    resource: str
    settings: dict[str, SettingReading]
    error: str


class SettingsSnapshot(TypedDict, total=False):
    """A session's settings snapshot (module docstring); times in s. ``format``, ``version``,
    ``session`` and ``sha256`` are added when it is stored."""

    format: str
    version: int
    session: int
    point: int
    taken_utc: str
    bench_time_s: float | None
    read_s: float
    instruments: dict[str, InstrumentSettings]
    error: str
    sha256: str


FORMAT = "labrig-settings-snapshot"
VERSION = 1
#: what an instrument entry says besides its settings, in display order
INSTRUMENT_FIELDS = ("section", "model", "instrument", "identity", "resource")
#: the sentence for a run that has no snapshot
NO_SNAPSHOT = ("no settings snapshot (an imported run, or one recorded before labrig stored "
               "settings snapshots, or interrupted before its first point)")


def _digest(body: Mapping[str, object]) -> str:
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def seal(snapshot: Mapping[str, object]) -> str:
    """``snapshot`` (without ``sha256``) as the JSON text stored, its checksum added;
    ``ValueError`` if it is not JSON or too long for an attribute."""
    body = {k: v for k, v in snapshot.items() if k != "sha256"}
    try:
        text = json.dumps({**body, "sha256": _digest(body)})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"settings snapshot is not JSON-serialisable: {exc}") from None
    check_text(text, "settings snapshot")
    return text


def unseal(text: str) -> SettingsSnapshot:
    """The snapshot stored as ``text``; ``ValueError`` saying what is wrong (not JSON, checksum
    mismatch, not a snapshot's shape)."""
    try:
        snap = json.loads(text)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(snap, dict) or snap.get("format") != FORMAT:
        raise ValueError(f"not a {FORMAT!r} object")
    stored = snap.pop("sha256", None)
    if stored != _digest(snap):
        raise ValueError("does not match its sha256 (flipped bytes?)")
    instruments = snap.get("instruments")
    if not isinstance(instruments, dict):
        raise ValueError("'instruments' is not an object")
    for name, entry in instruments.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("settings"), dict):
            raise ValueError(f"instrument {name!r} has no 'settings' object")
        for key, item in entry["settings"].items():
            if not isinstance(item, dict) or not isinstance(item.get("unit"), str) \
                    or ("value" in item) == ("error" in item):
                raise ValueError(f"{name} {key}: not {{value, unit}} or {{error, unit}}")
    return cast(SettingsSnapshot, snap)   # its shape checked above


def attr_name(session: int) -> str:
    """The attribute holding session ``session``'s snapshot (1: ``settings_snapshot``)."""
    return layout.SETTINGS_SNAPSHOT if session == 1 else f"{layout.SETTINGS_SNAPSHOT}.{session}"


def attr_names(group: h5py.Group) -> list[str]:
    """The run's snapshot attributes, in session order."""
    names = []
    for key in group.attrs.keys():
        if key == layout.SETTINGS_SNAPSHOT:
            names.append((1, key))
        elif key.startswith(layout.SETTINGS_SNAPSHOT + ".") and key.rsplit(".", 1)[1].isdigit():
            names.append((int(key.rsplit(".", 1)[1]), key))
    return [k for _, k in sorted(names)]


def write(group: h5py.Group, snapshot: SettingsSnapshot) -> str:
    """Store ``snapshot`` as the next session's attribute of the run ``group`` and flush;
    returns the attribute's name. A snapshot too long for an attribute is stored without its
    settings, saying so."""
    session = len(attr_names(group)) + 1
    body: SettingsSnapshot = {"format": FORMAT, "version": VERSION, "session": session,
                              **snapshot}
    try:
        text = seal(body)
    except ValueError as exc:
        body["instruments"] = {n: {**e, "settings": {}}
                               for n, e in (body.get("instruments") or {}).items()}
        body["error"] = f"settings not stored: {exc}"
        text = seal(body)
    name = attr_name(session)
    write_step(f"settings snapshot of {group.name}")
    group.attrs[name] = text
    group.file.flush()
    return name


def read(group: h5py.Group, path: str) -> list[SettingsSnapshot]:
    """Every snapshot of the run ``group`` at HDF5 ``path`` (first: the session that created
    it); :class:`~labrig.errors.ArchiveDamaged` naming the attribute if one is damaged."""
    out = []
    for name in attr_names(group):
        where = f"{path}.attrs[{name!r}]"
        try:
            text = group.attrs[name]
            if isinstance(text, bytes):
                text = text.decode("utf-8")
            out.append(unseal(str(text)))
        except READ_ERRORS as exc:
            raise fail(group, where, str(exc)) from None
    return out


# -- reading a snapshot: rows and differences ------------------------------------------------------

def value_text(item: SettingReading) -> str:
    """A setting's value as shown (``error: ...`` for a failed read)."""
    if "error" in item:
        return f"error: {item['error']}"
    v = item.get("value")
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.12g}"
    return str(v)


def entries(snapshot: SettingsSnapshot) -> dict[tuple[str, str], SettingReading]:
    """(instrument, setting) -> ``{value|error, unit}``; the instrument's own fields as the
    settings ``(section)``, ``(model)``, ``(instrument)``, ``(identity)``, ``(resource)``."""
    out: dict[tuple[str, str], SettingReading] = {}
    for name, entry in (snapshot.get("instruments") or {}).items():
        fields: Mapping[str, object] = entry
        for f in INSTRUMENT_FIELDS:
            if f in fields:
                v = fields[f]
                shown = v if v is None or isinstance(v, (str, int, float)) else str(v)
                out[(name, f"({f})")] = {"value": shown, "unit": ""}
        for key, item in entry.get("settings", {}).items():
            out[(name, key)] = item.copy()
    return out


def rows(snapshot: SettingsSnapshot) -> list[dict[str, str]]:
    """The snapshot as table rows: instrument, setting, value, unit."""
    return [{"instrument": inst, "setting": key, "value": value_text(item),
             "unit": item.get("unit", "")} for (inst, key), item in entries(snapshot).items()]


def _same(a: SettingReading, b: SettingReading) -> bool:
    if a.get("unit") != b.get("unit") or ("error" in a) != ("error" in b):
        return False
    if "error" in a:
        return bool(a["error"] == b["error"])
    va, vb = a.get("value"), b.get("value")
    if isinstance(va, float) and isinstance(vb, float) and math.isnan(va) and math.isnan(vb):
        return True
    return type(va) is type(vb) and bool(va == vb)


def _shown(item: SettingReading, other: SettingReading) -> str:
    """``value_text``, exact (``repr``) when the rounded texts of two different floats agree."""
    text = value_text(item)
    v = item.get("value")
    if isinstance(v, float) and text == value_text(other):
        return repr(v)
    return text


def diff(a: SettingsSnapshot, b: SettingsSnapshot) -> list[dict[str, str]]:
    """The settings of snapshots ``a`` and ``b`` that differ, then those only one has: rows
    of instrument, setting, ``a`` and ``b`` (the value shown, ``""`` where absent), unit and
    ``kind`` (``differs``, ``only a``, ``only b``)."""
    ea, eb = entries(a), entries(b)
    out = []
    for key in [*ea, *(k for k in eb if k not in ea)]:
        ia, ib = ea.get(key), eb.get(key)
        if ia is not None and ib is not None:
            if _same(ia, ib):
                continue
            kind, ta, tb = "differs", _shown(ia, ib), _shown(ib, ia)
            unit = ia.get("unit", "") if ia.get("unit") == ib.get("unit") else \
                f"{ia.get('unit', '')} / {ib.get('unit', '')}"
        elif ia is not None:
            kind, ta, tb, unit = "only a", value_text(ia), "", ia.get("unit", "")
        else:
            assert ib is not None
            kind, ta, tb, unit = "only b", "", value_text(ib), ib.get("unit", "")
        out.append({"instrument": key[0], "setting": key[1], "a": ta, "b": tb, "unit": unit,
                    "kind": kind})
    order = {"differs": 0, "only a": 1, "only b": 2}
    return sorted(out, key=lambda r: order[r["kind"]])
