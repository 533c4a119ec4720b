"""The configuration reference (docs/configuration.md), generated from the config models themselves.

Every :class:`~icpslam.config.Config` subclass in the package is found by importing every module of it, and each
field is listed with its type, default, unit, bounds and description (the field metadata that
:meth:`Config.reference_table` reads). A field whose value is itself a config links to that model's section and
lists only the values that differ from that model's own defaults, so every default appears in one place.
``icpslam config reference`` writes the page; ``--check`` fails when the checked-in page is stale (a test runs it).
"""

from __future__ import annotations

import enum
import importlib
import inspect
import math
import pkgutil
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from pydantic.fields import FieldInfo

import icpslam
from icpslam.config import Config

REGENERATE = ".venv/bin/icpslam config reference --out docs/configuration.md"
CHECK = ".venv/bin/icpslam config reference --check"

# Section titles per subpackage, in reading order; a subpackage missing here gets its own name, after these.
_SECTIONS: dict[str, str] = {
    "registration": "Registration (every ICP variant)",
    "slam": "SLAM pipelines: 2D ICP-SLAM, localization, MIM_SLAM, pose graphs",
    "mapping": "Occupancy grids",
    "spatial": "Point-cloud preprocessing",
    "multirobot": "Multi-robot alignment and merging",
    "fastslam": "FastSLAM",
    "datasets": "Dataset readers",
    "sim": "Simulators",
    "experiments": "Experiments (reproducible studies)",
}


def iter_config_classes(package: types.ModuleType = icpslam) -> list[type[Config]]:
    """Every Config subclass defined in ``package``, ordered by module and then by position in its module.

    All modules are imported first (an import error propagates: a module that cannot be imported cannot be
    documented, and CI must say so)."""
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if info.name.rsplit(".", 1)[-1] != "__main__":  # `python -m` entry points run when imported
            importlib.import_module(info.name)

    def walk(cls: type[Config]) -> Iterator[type[Config]]:
        for sub in cls.__subclasses__():
            yield sub
            yield from walk(sub)

    prefix = package.__name__ + "."
    found = {c for c in walk(Config) if c.__module__.startswith(prefix)}
    return sorted(found, key=lambda c: (c.__module__, inspect.getsourcelines(c)[1]))


def anchor(cls: type) -> str:
    """The markdown anchor of a class's section (unique even where two modules define the same class name)."""
    module = cls.__module__.removeprefix("icpslam.")
    return f"{module}.{cls.__name__}".replace(".", "-").lower()


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, Config)


def _type_name(tp: Any) -> str:
    """A short readable name of a field annotation (configs become links to their section)."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Annotated:  # an element bound, tuple[Annotated[float, Gt(0)], ...]: "float > 0"
        marks = [m for a in args[1:] for m in getattr(a, "metadata", None) or [a]]
        ops = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
        bounds = [f"{op} {getattr(m, k)}" for m in marks for k, op in ops.items() if hasattr(m, k)]
        return " ".join([_type_name(args[0]), ", ".join(bounds)]).strip()
    if origin is typing.Literal:
        return " \\| ".join(f"`{a.value if isinstance(a, enum.Enum) else a}`" for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("None" if a is type(None) else _type_name(a) for a in args)
    if origin is not None:
        name = getattr(origin, "__name__", str(origin))
        inner = ", ".join("..." if a is Ellipsis else _type_name(a) for a in args)
        return f"{name}[{inner}]"
    if _is_config(tp):
        return f"[{tp.__name__}](#{anchor(tp)})"
    if tp is type(None):
        return "None"
    return getattr(tp, "__name__", str(tp))


def _fmt_value(value: Any, unit: str = "-") -> str:
    """A default written for reading: short floats, enum values, degrees beside radians."""
    if isinstance(value, enum.Enum):
        return _fmt_value(value.value)
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        text = repr(value) if len(repr(value)) <= 8 else f"{value:.6g}"
        if unit == "rad" and math.isfinite(value) and value != 0.0:
            text += f" ({math.degrees(value):.4g} deg)"
        return text
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, tuple | list):
        inner = ", ".join(_fmt_value(v) for v in value)
        return f"({inner},)" if isinstance(value, tuple) and len(value) == 1 else f"({inner})"
    if isinstance(value, Path):
        return repr(str(value))
    return repr(value)


def _field_units(cls: type[Config]) -> dict[str, str]:
    return {row["name"]: row["unit"] for row in cls.reference_table()}


def _changes(value: Config, prefix: str = "") -> list[str]:
    """``name=value`` for every (nested) field of ``value`` that differs from its class's own defaults."""
    try:
        base = type(value)()
    except ValidationError:  # a model with required fields: list every value
        base = None
    units = _field_units(type(value))
    out: list[str] = []
    for name in type(value).model_fields:
        mine = getattr(value, name)
        theirs = getattr(base, name) if base is not None else object()
        if mine == theirs:
            continue
        if isinstance(mine, Config) and isinstance(theirs, Config) and type(mine) is type(theirs):
            out.extend(_changes(mine, f"{prefix}{name}."))
        elif isinstance(mine, Config):
            out.append(f"{prefix}{name}={type(mine).__name__}(...)")
            out.extend(_changes(mine, f"{prefix}{name}."))
        else:
            out.append(f"{prefix}{name}={_fmt_value(mine, units.get(name, '-'))}")
    return out


def _default_cell(info: FieldInfo, unit: str) -> str:
    if info.is_required():
        return "required"
    value = info.get_default(call_default_factory=True)
    if isinstance(value, Config):
        changes = _changes(value)
        name = f"[{type(value).__name__}](#{anchor(type(value))})"
        return f"{name} defaults" + (" except " + ", ".join(f"`{c}`" for c in changes) if changes else "")
    return f"`{_fmt_value(value, unit)}`"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def class_section(cls: type[Config]) -> str:
    """The markdown section of one config model: its summary and one table row per field."""
    doc = inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0]
    lines = [
        f'<a id="{anchor(cls)}"></a>',
        "",
        f"### {cls.__name__}",
        "",
        f"`{cls.__module__}.{cls.__name__}`" + (f": {' '.join(doc.split())}" if doc else ""),
        "",
        "| field | type | default | unit | bounds | description |",
        "|---|---|---|---|---|---|",
    ]
    for row in cls.reference_table():
        info = cls.model_fields[row["name"]]
        cells = [
            f"`{row['name']}`",
            _type_name(info.annotation),  # already escaped
            _cell(_default_cell(info, row["unit"])),
            _cell(row["unit"]),
            row["bounds"],
            _cell(row["description"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _section_of(cls: type) -> str:
    parts = cls.__module__.split(".")
    return parts[1] if len(parts) > 2 else parts[-1]


def generate() -> str:
    """The whole of docs/configuration.md."""
    classes = iter_config_classes()
    groups: dict[str, list[type[Config]]] = {}
    for cls in classes:
        groups.setdefault(_section_of(cls), []).append(cls)
    order = [s for s in _SECTIONS if s in groups] + sorted(s for s in groups if s not in _SECTIONS)
    n_fields = sum(len(c.model_fields) for c in classes)
    head = f"""# Configuration reference

<!-- Generated by icpslam.config_reference from the config models: do not edit by hand. -->

Every option of icpslam, generated from the configuration models themselves ({len(classes)} models,
{n_fields} fields): each field's meaning, type, default, unit and bounds. Do not edit this page by hand; after
changing a config model, regenerate it from the repository root with

```bash
{REGENERATE}
```

and CI (`tests/test_docs_config_reference.py`, or `{CHECK}`) fails while the
checked-in page differs from the models.

**Using these options.** Every pipeline command writes the complete configuration it ran with to
`OUT/config.yaml` (nested models as nested mappings; values computed from the fields under `derived`, which is
ignored on reading). That file, or a hand-written YAML holding only the fields you change, is accepted back by
`--config FILE` (`slam2d`, `localize2d`, `slam3d`, `map2d`, `register pair`). The landmark commands take
`--set KEY=VALUE` instead (`fastslam`, `multirobot mrclam`, `experiment multirobot`; see their `options`
subcommands). From Python every model is a frozen pydantic model: `Model.create(**values)` validates (a bad
value raises `ConfigError` naming the field), `cfg.replace(name=value)` returns a changed copy,
`Model.from_yaml(path)` reads a file and `cfg.to_yaml()` writes one. Unknown fields are errors, not ignored.

A default written as "Model defaults except `a.b=1`" is that model's own defaults (its section, linked)
with those values changed. A partial mapping for such a block in a hand-written YAML is completed from that
default (the parent's), so it changes only the values it names. Angles in radians are also shown in degrees.
Bounds are checked when a config is built.

## Contents

"""
    toc = []
    for s in order:
        toc.append(f"- {_SECTIONS.get(s, s)}: " + ", ".join(f"[{c.__name__}](#{anchor(c)})" for c in groups[s]))
    body = []
    for s in order:
        body.append(f"## {_SECTIONS.get(s, s)}\n")
        body.extend(class_section(c) for c in groups[s])
    return head + "\n".join(toc) + "\n\n" + "\n".join(body)


def check(path: str | Path) -> bool:
    """True when the page at ``path`` is exactly what :func:`generate` writes now."""
    p = Path(path)
    return p.is_file() and p.read_text(encoding="utf-8") == generate()
