"""JSON encoding of attribute values (parameters, identities, motor truth, fit results)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import PurePath
from typing import TypeAlias

import numpy as np

from labrig.store.layout import MAX_TEXT_ATTR_BYTES

__all__ = ["JSONScalar", "JSONValue", "JSONObject", "to_json", "from_json", "object_from_json",
           "check_text"]

#: a JSON leaf as :func:`json.loads` gives it
JSONScalar: TypeAlias = "str | int | float | bool | None"
#: any JSON value as :func:`json.loads` gives it
JSONValue: TypeAlias = "JSONScalar | list[JSONValue] | dict[str, JSONValue]"
#: a JSON object (a stored fit's result, a ``--json`` output)
JSONObject: TypeAlias = "dict[str, JSONValue]"


def _default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, PurePath):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def to_json(value: object, field: str) -> str:
    """``value`` as JSON text; ``ValueError`` naming ``field`` if it can't be encoded."""
    try:
        text = json.dumps(value, default=_default, sort_keys=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field} must be JSON-serialisable (dicts, lists, str, numbers, "
                         f"numpy values, dataclasses): {exc}") from None
    check_text(text, field)
    return text


def check_text(text: str, field: str) -> None:
    """``ValueError`` if ``text`` is too long for an HDF5 attribute."""
    n = len(text.encode("utf-8"))
    if n > MAX_TEXT_ATTR_BYTES:
        raise ValueError(f"{field} is {n} bytes; at most {MAX_TEXT_ATTR_BYTES} bytes are allowed")


def from_json(text: str) -> JSONValue:
    """Inverse of :func:`to_json` (``None`` for empty text)."""
    value: JSONValue = json.loads(text) if text else None
    return value


def object_from_json(text: str, field: str) -> dict[str, object]:
    """The JSON object ``text`` holds (``{}`` for empty text or ``null``); ``ValueError`` naming
    ``field`` for any other JSON value."""
    value = from_json(text)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"{field} is {type(value).__name__} {value!r}, not a JSON object")
    out: dict[str, object] = dict(value)
    return out
