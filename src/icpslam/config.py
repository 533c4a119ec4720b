"""Typed configuration objects: one place for each default, with description, unit and bounds per field.

Every config is a frozen pydantic model whose fields are declared with :func:`field`, which records the unit
next to the description. ``to_yaml`` dumps all values (and derived ones, via ``derived()``) so a run's
``config.yaml`` is complete; ``reference_table`` lists every field for the docs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from icpslam.errors import ConfigError


def _deep_merge(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in changes.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml_mapping(path: str | Path, expected: str = "a mapping of config fields") -> dict[str, Any]:
    """The mapping in a YAML config file, without the ``derived`` blocks ``to_yaml`` writes (they are outputs, not
    settings); an unreadable file or a document that is not a mapping is a :class:`ConfigError`."""
    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read config: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected {expected}")
    return _without_derived(doc)


def _without_derived(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: _without_derived(v) if isinstance(v, dict) else v for k, v in doc.items() if k != "derived"}


def field(
    default: Any,
    description: str,
    unit: str = "-",
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """Declare a config field with its description, unit and bounds (the unit lands in the JSON schema)."""
    return Field(
        default,
        description=description,
        ge=ge,
        gt=gt,
        le=le,
        lt=lt,
        json_schema_extra={"unit": unit},
    )


class Config(BaseModel):
    """Base of every icpslam configuration object."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _complete_nested(cls, data: Any) -> Any:
        # A partial mapping for a nested config field (from YAML or keyword arguments) is completed from the
        # *parent's* default for that field, not from the nested model's own defaults: otherwise
        # `frontend: {registration: {max_iterations: 10}}` would silently drop the front end's other settings.
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, value in data.items():
            info = cls.model_fields.get(name)
            if info is not None and isinstance(info.default, Config) and isinstance(value, dict):
                out[name] = _deep_merge(info.default.model_dump(), value)
        return out

    @classmethod
    def create(cls, **values: Any) -> Self:
        """Build a config, turning pydantic's validation error into a :class:`ConfigError`."""
        try:
            return cls(**values)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            raise ConfigError(f"{cls.__name__}.{loc}: {first['msg']}") from None

    def replace(self, **changes: Any) -> Self:
        """A copy with some fields changed, validated."""
        return self.create(**{**self.model_dump(), **changes})

    def derived(self) -> dict[str, Any]:
        """Values computed from the fields, saved in config.yaml beside them (override in subclasses)."""
        return {}

    def to_dict(self) -> dict[str, Any]:
        out = self.model_dump(mode="json")
        derived = self.derived()
        if derived:
            out["derived"] = derived
        return out

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Self:
        return cls.create(**read_yaml_mapping(path))

    @classmethod
    def from_file(cls, path: str | Path | None) -> Self:
        """The defaults (``path`` None), a YAML of this class's fields, or a run's config.yaml, which nests them
        under the class name (so a run's config.yaml is a valid ``--config``)."""
        if path is None:
            return cls()
        doc = read_yaml_mapping(path)
        if isinstance(doc.get(cls.__name__), dict):
            doc = doc[cls.__name__]
        return cls.create(**doc)

    def with_overrides(self, changes: Mapping[str, Any]) -> Self:
        """A copy with (possibly nested) fields changed: ``{"frontend": {"registration": {"method": ...}}}``."""
        if not changes:
            return self
        return self.create(**_deep_merge(self.model_dump(), dict(changes)))

    @classmethod
    def reference_table(cls) -> list[dict[str, str]]:
        """One row per field: name, type, default, unit, bounds, description."""
        rows = []
        for name, info in cls.model_fields.items():
            extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
            bounds = []
            for meta in info.metadata:
                for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                    val = getattr(meta, attr, None)
                    if val is not None:
                        bounds.append(f"{sym} {val}")
            rows.append(
                {
                    "name": name,
                    "type": getattr(info.annotation, "__name__", str(info.annotation)),
                    "default": repr(info.default),
                    "unit": str(extra.get("unit", "-")),
                    "bounds": ", ".join(bounds),
                    "description": info.description or "",
                }
            )
        return rows


def parse_overrides(items: Sequence[str] | None, configs: Mapping[str, type[Config]]) -> dict[str, dict[str, Any]]:
    """``--set KEY=VALUE`` items -> one nested mapping of changes per config (values parsed as YAML).

    ``KEY`` is ``PREFIX.FIELD[.SUB...]`` (``PREFIX`` one of ``configs``) or ``FIELD[.SUB...]`` when exactly one of
    the configs has that top-level field; nested fields of nested configs are reached with dots
    (``frontend.registration.method=point_to_point``). An unknown or ambiguous key is a :class:`ConfigError`
    listing what is known; the values themselves are checked when the configs are built."""
    out: dict[str, dict[str, Any]] = {k: {} for k in configs}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: cannot parse the value {raw!r}: {exc}") from None
        parts = key.split(".")
        if parts[0] in configs and len(parts) > 1 and parts[1] in configs[parts[0]].model_fields:
            owners, path = [parts[0]], parts[1:]
        else:
            owners = [p for p, c in configs.items() if parts[0] in c.model_fields]
            path = parts
        if not owners:
            known = sorted({f for c in configs.values() for f in c.model_fields})
            prefixes = f" (prefixes: {', '.join(sorted(configs))})" if len(configs) > 1 else ""
            raise ConfigError(f"--set {key}: no such option{prefixes}; known: {', '.join(known)}")
        if len(owners) > 1:
            raise ConfigError(f"--set {key}: ambiguous, prefix it with one of {owners}")
        node = out[owners[0]]
        for name in path[:-1]:
            child = node.setdefault(name, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: {name} is set twice, once as a value")
            node = child
        node[path[-1]] = value
    return out
