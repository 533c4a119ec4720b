"""``icpslam ros slam2d | localize2d | slam3d``: the pipelines as ROS 1 nodes (docs/ros.md).

Arguments after the options go to ROS as on any node: remappings (``scan:=/base_scan``), private parameters
(``_node/odom_source:=tf``, ``_slam2d/mode:=frontend``), ``__name:=...``. ``--config`` / ``--set`` give the
configuration that the ROS parameters then override, field by field.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)

_ROS_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _print_status(status: dict[str, object]) -> None:
    import json

    print(json.dumps(status, sort_keys=True))


@app.command("slam2d", context_settings=_ROS_ARGS)
def slam2d(ctx: typer.Context, config: o.ConfigFile = None, set_: o.Set = None) -> None:
    """2D ICP-SLAM on /scan + /odom: /map, map -> odom on /tf, /path, /pose; services ~save_map, ~finish."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.config import parse_overrides
    from icpslam.ros.core import RosNodeConfig
    from icpslam.ros.ros1 import run_node
    from icpslam.slam2d.pipeline import Slam2DConfig

    ov = parse_overrides(set_, {"slam2d": Slam2DConfig, "node": RosNodeConfig})
    bases = {
        "node": RosNodeConfig().with_overrides(ov["node"]),
        "slam2d": Slam2DConfig.from_file(config).with_overrides(ov["slam2d"]),
    }
    _print_status(run_node("slam2d", bases, ctx.args))


@app.command("localize2d", context_settings=_ROS_ARGS)
def localize2d(
    ctx: typer.Context,
    map_yaml: Annotated[Path, typer.Option("--map", "-m", help="map_server YAML of the saved map.")],
    config: o.ConfigFile = None,
    set_: o.Set = None,
) -> None:
    """Localization in a saved map on /scan + /odom, started by /initialpose (RViz) or globally: /pose, map -> odom."""
    from icpslam.config import parse_overrides
    from icpslam.ros.core import RosNodeConfig
    from icpslam.ros.ros1 import run_node
    from icpslam.slam2d.localization import LocalizationConfig

    ov = parse_overrides(set_, {"localization": LocalizationConfig, "node": RosNodeConfig})
    bases = {
        "node": RosNodeConfig().with_overrides(ov["node"]),
        "localization": LocalizationConfig.from_file(config).with_overrides(ov["localization"]),
    }
    _print_status(run_node("localize2d", bases, ctx.args, map_yaml=map_yaml))


@app.command("slam3d", context_settings=_ROS_ARGS)
def slam3d(ctx: typer.Context, config: o.ConfigFile = None, set_: o.Set = None) -> None:
    """MIM_SLAM on /points (PointCloud2): map -> LiDAR on /tf, /path, /pose, /map_points; service ~finish."""
    from icpslam.config import parse_overrides
    from icpslam.ros.core import RosNodeConfig
    from icpslam.ros.ros1 import run_node
    from icpslam.runs.slam3d import load_config
    from icpslam.slam3d.mim_slam import MimSlamConfig

    ov = parse_overrides(set_, {"mim": MimSlamConfig, "node": RosNodeConfig})
    bases = {
        "node": RosNodeConfig(base_frame="", odom_source="none").with_overrides(ov["node"]),
        "mim": load_config(config).with_overrides(ov["mim"]),
    }
    _print_status(run_node("slam3d", bases, ctx.args))
