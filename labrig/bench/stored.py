"""A run's stored bench-file text, parsed once with the bench-file reader
(:mod:`labrig.bench.config`): :class:`StoredBench`, and :func:`stored_bench` for a stored run
(:class:`labrig.store.Run`). Lives in the bench layer because it parses with the bench's
schema; the store below only keeps the text (``Run.bench_text``)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from labrig.bench.config import BenchConfig
    from labrig.bench.registry import BenchValue, Key
    from labrig.store import Run

__all__ = ["StoredBench", "stored_bench"]


@dataclass(frozen=True)
class StoredBench:
    """A run's stored bench-file text, parsed once.

    ``config``: the bench-file reader's result (:func:`labrig.bench.config.parse_bench`: every
    section validated, defaults filled in) when the text is a bench file labrig accepts today,
    else None and ``problem`` says why (no text, a partial bench such as a synthetic run's, an
    older labrig's keys); ``given``: the tables the text itself holds (empty for no text or
    invalid TOML).
    """

    text: str
    config: BenchConfig | None
    problem: str
    given: dict[str, dict[str, object]]

    @classmethod
    def parse(cls, text: str, source: str = "<stored bench>") -> StoredBench:
        from labrig.bench.config import parse_bench

        try:
            raw = tomllib.loads(text or "")
        except tomllib.TOMLDecodeError as exc:
            return cls(text, None, f"{source}: not valid TOML: {exc}", {})
        given = {k: dict(v) for k, v in raw.items() if isinstance(v, dict)}
        if not text:
            return cls(text, None, f"{source}: no bench text", given)
        try:
            return cls(text, parse_bench(text, source), "", given)
        except ValueError as exc:
            return cls(text, None, str(exc), given)

    def _key(self, section: str, key: str) -> Key | None:
        """The schema ``Key`` of ``[section] key`` for the text's model (None if unknown)."""
        from labrig.bench.config import schema

        model = self.given.get(section, {}).get("model")
        try:
            keys = schema(section, model if isinstance(model, str) else None)
        except ValueError:
            try:
                keys = schema(section)
            except ValueError:
                return None
        return keys.get(key)

    def given_value(self, section: str, key: str) -> BenchValue | None:
        """``[section] key`` as the text gives it, if the bench-file schema accepts it (checked
        by its ``Key``), else None."""
        if section not in self.given or key not in self.given[section]:
            return None
        if self.config is not None:
            return self.config.sections[section][key]
        decl = self._key(section, key)
        if decl is None:
            return None
        try:
            return decl.check(self.given[section][key], f"[{section}] {key}")
        except ValueError:
            return None

    def value(self, section: str, key: str) -> BenchValue:
        """``[section] key``: the validated bench file's value (defaults filled in), else the
        text's own value the schema accepts, else the schema default of the section's model
        (``KeyError`` for a key without one: not in the schema, or required)."""
        if self.config is not None and key in self.config.sections.get(section, {}):
            return self.config.sections[section][key]
        v = self.given_value(section, key)
        if v is not None:
            return v
        default = None if (decl := self._key(section, key)) is None else decl.default_value
        if default is None:
            raise KeyError(f"[{section}] {key}: not in the stored bench, and no schema default")
        return default


def stored_bench(run: Run) -> StoredBench:
    """The stored bench file of ``run`` (a :class:`labrig.store.Run`), parsed."""
    return StoredBench.parse(run.bench_text, f"bench file of {run.name}")
