"""Defaults shown in ``--help`` for options that override a configuration field (their own default is None: "use
the config's") must be the config's default: the config model is the one place a default is defined, and this test
keeps the help text, which cannot import the models without slowing ``icpslam --help``, in step with it."""

from __future__ import annotations

import re
from typing import Any

import pytest
import typer

from icpslam.cli.main import app
from icpslam.config import Config
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.mapping.grid import OccupancyGridConfig
from icpslam.slam2d.pipeline import Slam2DConfig
from icpslam.slam3d.config import MimSlamConfig

SHOWN = re.compile(r"\[default: ([^\]]+)\]")

# (command path, option) -> (config model, dotted field); how a bool default is shown: --x/--no-x
OVERRIDES: dict[tuple[str, str], tuple[type[Config], str]] = {
    ("slam2d", "--mode"): (Slam2DConfig, "mode"),
    ("slam2d", "--method"): (Slam2DConfig, "frontend.registration.method"),
    ("slam3d", "--levels"): (MimSlamConfig, "levels"),
    ("slam3d", "--planar"): (MimSlamConfig, "planar"),
    ("benchmark lidar", "--levels"): (MimSlamConfig, "levels"),
    ("fastslam mrclam", "--variant"): (FastSLAMConfig, "variant"),
    ("fastslam mrclam", "--particles"): (FastSLAMConfig, "n_particles"),
    ("map2d", "--resolution"): (OccupancyGridConfig, "resolution"),
    ("map2d", "--max-range"): (OccupancyGridConfig, "max_range"),
    ("map2d", "--miss-range"): (OccupancyGridConfig, "miss_range"),
}


def _commands(cmd: Any, path: str = "") -> dict[str, Any]:
    out = {path: cmd} if path else {}
    if hasattr(cmd, "commands"):  # a group (typer may bring its own copy of click: no isinstance)
        for name, sub in cmd.commands.items():
            out.update(_commands(sub, f"{path} {name}".strip()))
    return out


COMMANDS = _commands(typer.main.get_command(app))


def _default(cls: type[Config], dotted: str) -> Any:
    value: Any = cls()
    for part in dotted.split("."):
        value = getattr(value, part)
    return value


def _shown(value: Any, option: str) -> str:
    if isinstance(value, bool):
        return option.lstrip("-") if value else "no-" + option.lstrip("-")
    if isinstance(value, float) and value.is_integer():
        return f"{value:g}"
    return str(value)


@pytest.mark.parametrize("key", sorted(OVERRIDES), ids=lambda k: f"{k[0]} {k[1]}")
def test_shown_default_is_the_configs(key: tuple[str, str]) -> None:
    command, option = key
    param = next(p for p in COMMANDS[command].params if option in getattr(p, "opts", ()))
    found = SHOWN.findall(getattr(param, "help", "") or "")
    assert found, f"{command} {option}: its help does not show the config's default"
    cls, field = OVERRIDES[key]
    assert found[0] == _shown(_default(cls, field), option), f"{command} {option}: help says {found[0]}"


def test_every_shown_default_of_an_override_is_checked() -> None:
    unchecked = [
        (name, opt)
        for name, cmd in COMMANDS.items()
        for p in cmd.params
        if SHOWN.search(getattr(p, "help", "") or "")
        for opt in p.opts[:1]
        if (name, opt) not in OVERRIDES
    ]
    assert not unchecked, f"help texts showing a default this test does not check: {unchecked}"
