"""Typed configuration objects: one place for each default, with description, unit and bounds per field.

Every config is a frozen pydantic model whose fields are declared with :func:`field`, which records the unit
next to the description. ``to_yaml`` dumps all values (and derived ones, via ``derived()``) so a run's
``config.yaml`` is complete; ``reference_table`` lists every field for the docs.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Self, get_args, get_origin

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from icpslam.errors import ConfigError, DataFormatError, InputError
from icpslam.inputs import read_yaml


def _deep_merge(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in changes.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml_mapping(path: str | Path, expected: str = "a mapping of config fields") -> dict[str, Any]:
    """The mapping in a YAML config file, without the ``derived`` blocks ``to_yaml`` writes (they are outputs, not
    settings); a file that cannot be read as YAML (missing, binary, a syntax error: named with its line) or a
    document that is not a mapping is a :class:`ConfigError`."""
    try:
        doc = read_yaml(path, f"a YAML config ({expected})") or {}
    except DataFormatError as exc:  # a config that cannot be read is a configuration error, named the same way
        raise ConfigError(str(exc)) from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected {expected}, found a YAML {type(doc).__name__}")
    return _without_derived(doc)


def _without_derived(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: _without_derived(v) if isinstance(v, dict) else v for k, v in doc.items() if k != "derived"}


def describe_validation_error(cls: type[BaseModel] | None, exc: ValidationError) -> str:
    """pydantic's first validation error as one line: ``Class.field.sub: what is wrong (got VALUE)``; an unknown
    field lists the known ones. ``cls`` None: the model named in the error (a config built without ``create``)."""
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    title = cls.__name__ if cls is not None else exc.title
    name = f"{title}.{loc}" if loc else title
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        model: Any = cls if cls is not None else _model_named(exc.title)
        for part in first["loc"][:-1]:  # down the nested configs to the one that has no such field
            fields = getattr(model, "model_fields", {})
            model = fields[str(part)].annotation if str(part) in fields else None
        known = sorted(getattr(model, "model_fields", {}))
        return f"{name}: unknown field" + (f" (known: {', '.join(known)})" if known else "")
    given = first.get("input")
    if loc and not isinstance(given, dict | BaseModel):
        return f"{name}: {msg} (got {given!r})"
    return f"{name}: {msg}"


def _model_named(title: str) -> type[BaseModel] | None:
    stack: list[type[BaseModel]] = [Config]
    while stack:
        c = stack.pop()
        if c.__name__ == title:
            return c
        stack.extend(c.__subclasses__())
    return None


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


def _range_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """The (lower, upper) field pairs whose names differ by one word, min / max (min_range / max_range,
    range_min / range_max, elevation_min_deg / elevation_max_deg)."""
    out = []
    for n in names:
        parts = n.split("_")
        for i, word in enumerate(parts):
            other = "_".join([*parts[:i], "max", *parts[i + 1 :]])
            if word == "min" and other in names:
                out.append((n, other))
    return out


# YAML 1.1 (PyYAML, `--set` values and config files) reads these words as booleans.
_YAML_WORDS = {True: ("on", "yes", "true", "y"), False: ("off", "no", "false", "n")}


def _yaml_word(annotation: Any, value: bool) -> Any:
    """A boolean that YAML made of a choice's word (`deskew: off`, `--set continuous_time=off`): the choice, when
    the field is a choice of strings holding one of the words YAML reads as that boolean; else the boolean."""
    choices = get_args(annotation) if get_origin(annotation) is Literal else ()
    for word in _YAML_WORDS[value]:
        if word in choices:
            return word
    return value


class Config(BaseModel):
    """Base of every icpslam configuration object.

    Every number must be finite (``allow_inf_nan=False``: a NaN would pass no bound and poison every result), and
    every pair of fields whose names differ by min / max (``min_range`` / ``max_range``) must be in order."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @model_validator(mode="after")
    def _ordered_ranges(self) -> Self:
        for lo, hi in _range_pairs(list(type(self).model_fields)):
            a, b = getattr(self, lo), getattr(self, hi)
            if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool) and a > b:
                raise ValueError(f"{lo} ({a:g}) is above {hi} ({b:g})")
        return self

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
            elif info is not None and isinstance(value, bool):
                out[name] = _yaml_word(info.annotation, value)
        return out

    @classmethod
    def create(cls, **values: Any) -> Self:
        """Build a config, turning pydantic's validation error into a :class:`ConfigError` (one line: the field,
        what is wrong, the value given)."""
        try:
            return cls(**values)
        except ValidationError as exc:
            raise ConfigError(describe_validation_error(cls, exc)) from None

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
        doc = read_yaml_mapping(path)
        try:
            return cls.create(**doc)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None

    @classmethod
    def from_file(cls, path: str | Path | None) -> Self:
        """The defaults (``path`` None), a YAML of this class's fields, or a run's config.yaml, which nests them
        under the class name (so a run's config.yaml is a valid ``--config``)."""
        if path is None:
            return cls()
        doc = read_yaml_mapping(path)
        if isinstance(doc.get(cls.__name__), dict):
            doc = doc[cls.__name__]
        try:
            return cls.create(**doc)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None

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


def physical_memory_bytes() -> int:
    """The machine's physical memory (bytes); 16 GiB where the platform does not say."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return 16 << 30


def check_memory(nbytes: float, what: str, hint: str = "") -> None:
    """The resource guard: an allocation of ``nbytes`` for ``what`` that exceeds the machine's physical memory (it
    would fail, or swap for hours) is an :class:`InputError` before anything is allocated or written. ``hint``
    says which option or input value to look at."""
    limit = physical_memory_bytes()
    if not nbytes <= limit:  # NaN included
        more = f": {hint}" if hint else ""
        raise InputError(f"{what} would need {_size(nbytes)}, more than this machine's {_size(limit)}{more}")


def _size(nbytes: float) -> str:
    if not math.isfinite(nbytes):
        return "an unbounded amount of memory"
    for unit, scale in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} bytes"
