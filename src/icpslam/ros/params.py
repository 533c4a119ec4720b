"""ROS parameters that mirror the typed configs: one mapping, derived from the config models.

A node's private parameters are its configs' fields, one section per config (``~slam2d/frontend/registration/
method``, ``~node/scan_topic``), the same names and nesting as ``--set slam2d.frontend.registration.method=...``
and a run's ``config.yaml``. :func:`config_params` gives the values to declare on the parameter server (every field
with its value, so ``rosparam list`` shows them all); :func:`configs_from_params` reads them back, validated by the
configs themselves (a bad value or an unknown name is a :class:`~icpslam.errors.ConfigError` naming the
parameter). Nothing here imports ROS: the parameter server's dictionaries are plain ``dict``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from icpslam.config import Config
from icpslam.errors import ConfigError

C = TypeVar("C", bound=Config)


def _ros_value(value: Any) -> Any:
    """A config value as the parameter server stores it (tuples as lists, nested mappings kept; None has no
    XML-RPC form and is left out by the caller)."""
    if isinstance(value, dict):
        return {k: _ros_value(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_ros_value(v) for v in value]
    return value


def config_params(configs: Mapping[str, Config]) -> dict[str, Any]:
    """``{section: {field: value, ...}}`` for every field of every config (nested configs as nested dicts; fields
    whose value is None are left unset, which reads back as None)."""
    return {name: _ros_value(cfg.model_dump(mode="json")) for name, cfg in configs.items()}


def _known(cls: type[Config], doc: Mapping[str, Any], where: str) -> None:
    """Every key of ``doc`` must be a field of ``cls`` (recursively for nested configs)."""
    for key, value in doc.items():
        info = cls.model_fields.get(key)
        if info is None:
            raise ConfigError(f"ROS parameter {where}/{key}: no such field of {cls.__name__}; known: "
                              f"{', '.join(cls.model_fields)}")  # fmt: skip
        sub = info.annotation
        if isinstance(value, dict) and isinstance(sub, type) and issubclass(sub, Config):
            _known(sub, value, f"{where}/{key}")


def config_from_params(base: C, doc: Mapping[str, Any] | None, where: str) -> C:
    """``base`` with the fields that the parameter dictionary ``doc`` sets (nested), validated."""
    if not doc:
        return base
    _known(type(base), doc, where)
    try:
        return base.with_overrides(dict(doc))
    except ConfigError as exc:  # the config names the field (Slam2DConfig.grid.resolution: ...)
        raise ConfigError(f"ROS parameters under {where}: {exc}") from None


def configs_from_params(bases: Mapping[str, Config], params: Mapping[str, Any], namespace: str = "~") -> dict[str, Any]:
    """Every config of ``bases`` with the node's private parameters ``params`` (``rospy.get_param("~")``) applied;
    a section that is not one of ``bases`` is a ConfigError."""
    unknown = sorted(set(params) - set(bases))
    if unknown:
        raise ConfigError(f"ROS parameters {', '.join(namespace + u for u in unknown)}: unknown sections "
                          f"(known: {', '.join(namespace + b for b in bases)})")  # fmt: skip
    return {name: config_from_params(base, params.get(name), namespace + name) for name, base in bases.items()}
