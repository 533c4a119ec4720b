"""``icpslam localize2d INPUT --map map.yaml [--initial x,y,theta] -o DIR``: localization in a saved map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def localize2d(
    input: Annotated[Path, typer.Argument(help="CARMEN log or ROS bag to localize.")],
    map_yaml: Annotated[Path, typer.Option("--map", "-m", help="map_server YAML of the saved map.")],
    out: o.Out,
    initial: Annotated[
        str | None, typer.Option(help="Initial pose x,y,theta (m, m, rad); omitted = global relocalization.")
    ] = None,
    config: o.ConfigFile = None,
    set_: o.Set = None,
    reader: o.LaserReader = None,
    range_max: o.RangeMax = None,
    scan_topic: o.ScanTopic = None,
    odom_topic: o.OdomTopic = None,
    truth_topic: o.TruthTopic = None,
    base_frame: o.BaseFrame = None,
    start: o.Start = 0,
    count: o.Count = None,
    stride: o.Stride = 1,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
    viz: o.Viz = None,
    viz_save: o.VizSave = None,
    viz_port: o.VizPort = 8765,
) -> None:
    """Track the robot in a saved map by scan-to-map matching; relocalize globally when lost or unknown."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    import numpy as np

    from icpslam.cli.progress import counter, live_view
    from icpslam.config import parse_overrides
    from icpslam.console import print_table
    from icpslam.runs.localize2d import localize2d as run_localize2d
    from icpslam.runs.slam2d import LaserInput
    from icpslam.slam2d.localization import LocalizationConfig

    cfg = LocalizationConfig.from_file(config)
    cfg = cfg.with_overrides(parse_overrides(set_, {"localization": LocalizationConfig})["localization"])
    init = None if initial is None else np.array(o.parse_pose(initial))
    inp = LaserInput(input, reader, range_max, scan_topic, odom_topic, truth_topic, base_frame, start, count, stride)
    with counter("localize2d", quiet) as tick, live_view(viz, viz_save, viz_port) as observer:
        run = run_localize2d(
            inp, map_yaml, cfg, out, initial=init, overwrite=overwrite, progress=tick, observer=observer
        )
    print_table(f"icpslam localize2d: {input.name} in {map_yaml.name}", ("quantity", "value"), run.summary())
