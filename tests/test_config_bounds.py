"""Issue 19, "validate before work": every numeric field of every config model has bounds. A field (or each element
of a tuple field) given -1e9 or 1e12 must be refused by its bound or a validator, unless it is a signed quantity
listed below with the reason that no bound applies."""

from __future__ import annotations

import typing
from typing import Any

import pytest
from pydantic import ValidationError

from icpslam.config import Config
from icpslam.config_reference import iter_config_classes
from icpslam.errors import IcpSlamError

# (model, field): why any value is meaningful
SIGNED = {
    ("DemoConfig", "localization_offset"): "an offset (x, y, yaw) of the initial guess, of either sign",
    ("Table1Config", "rotation_deg"): "the rotation between the two clouds, of either sign",
    ("Table1Config", "translation_x"): "the translation between the two clouds, of either sign",
    ("DiffDriveConfig", "laser_x"): "a mounting offset in base_link, of either sign",
    ("DiffDriveConfig", "laser_y"): "a mounting offset in base_link, of either sign",
    ("DiffDriveConfig", "laser_yaw"): "a mounting angle in base_link, of either sign",
}


def _scalar(annotation: Any) -> tuple[type | None, bool]:
    """(int or float, whether a tuple of them) of a field's annotation; (None, False) for any other field."""
    if typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is tuple:
        inner, is_tuple = _scalar(args[0]) if args else (None, False)
        return (inner, True) if inner is not None and not is_tuple else (None, False)
    if annotation in (int, float):
        return annotation, False
    if len(args) == 1 and typing.get_origin(annotation) is not None:  # X | None
        return _scalar(args[0])
    return None, False


def _numeric_fields() -> list[tuple[type[Config], str, type, bool]]:
    found = []
    for cls in iter_config_classes():
        for name, info in cls.model_fields.items():
            kind, is_tuple = _scalar(info.annotation)
            if kind is not None and info.annotation is not bool:
                found.append((cls, name, kind, is_tuple))
    return found


FIELDS = _numeric_fields()


def _refused(cls: type[Config], name: str, value: Any) -> bool:
    try:
        cls(**{name: value})
    except (ValidationError, IcpSlamError):
        return True
    return False


@pytest.mark.parametrize(("cls", "name", "kind", "is_tuple"), FIELDS,
                         ids=[f"{c.__name__}.{n}" for c, n, _, _ in FIELDS])  # fmt: skip
def test_every_numeric_config_field_is_bounded(cls: type[Config], name: str, kind: type, is_tuple: bool) -> None:
    if (cls.__name__, name) in SIGNED:
        pytest.skip(f"signed: {SIGNED[(cls.__name__, name)]}")
    low, high = (kind(-1e9), kind(1e12))
    default = cls.model_fields[name].default
    n = len(default) if is_tuple and default else 1  # a fixed-length tuple (x, y, yaw) keeps its length
    values = [(low,) * n, (high,) * n] if is_tuple else [low, high]
    refused = [v for v in values if _refused(cls, name, v)]
    assert refused, f"{cls.__name__}.{name} accepts both {values[0]} and {values[1]}: give it a bound"


def test_the_scan_found_the_fields() -> None:
    names = {(c.__name__, n) for c, n, _, _ in FIELDS}
    assert ("RegistrationConfig", "pyramid_voxel_sizes") in names  # a tuple field
    assert ("StudyConfig", "max_time_s") in names  # an optional field
    assert len(names) > 300
    assert set(SIGNED) <= names


def test_yaml_words_that_read_as_booleans_stay_the_choices_they_name() -> None:
    """`--set continuous_time=off` and `deskew: off` in a config file: YAML 1.1 reads `off` as False; a choice of
    strings holding that word gets the word back, and a field that is not a choice still refuses the boolean."""
    from icpslam.config import parse_overrides
    from icpslam.errors import ConfigError
    from icpslam.slam3d.config import MimSlamConfig

    changes = parse_overrides(["continuous_time=off", "deskew=off"], {"mim": MimSlamConfig})["mim"]
    cfg = MimSlamConfig().with_overrides(changes)
    assert (cfg.continuous_time, cfg.deskew) == ("off", "off")
    assert MimSlamConfig.create(continuous_time=False).continuous_time == "off"
    with pytest.raises(ConfigError):
        MimSlamConfig.create(continuous_time=True)  # no choice reads as True
    with pytest.raises(ConfigError):
        MimSlamConfig.create(method=False)
