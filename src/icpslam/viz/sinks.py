"""``--viz`` / ``--viz-save`` as an observer: the Rerun viewer, a ``.rrd`` recording, a Foxglove WebSocket server."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from icpslam.errors import InputError
from icpslam.viz.observer import Fanout, Observer

VIEWERS = ("rerun", "foxglove")


def open_viz(viewers: Sequence[str] = (), save: str | Path | None = None, port: int = 8765,
             map_period: float = 1.0) -> Observer | None:  # fmt: skip
    """The observer of ``--viz VIEWER`` (repeatable: rerun spawns the Rerun viewer, foxglove serves on ``port``) and
    ``--viz-save FILE.rrd`` (a Rerun recording, no viewer); None when neither is asked for."""
    unknown = [v for v in viewers if v not in VIEWERS]
    if unknown:
        raise InputError(f"--viz {unknown[0]}: expected one of {', '.join(VIEWERS)}")
    if save is not None and Path(save).suffix != ".rrd":
        raise InputError(f"--viz-save {save}: a Rerun recording must end in .rrd")
    sinks: list[Observer] = []
    if save is not None or "rerun" in viewers:
        from icpslam.viz.rerun_sink import RerunSink  # lazy: rerun-sdk loads only when asked for

        if save is not None:
            sinks.append(RerunSink(save, map_period))
        if "rerun" in viewers:
            sinks.append(RerunSink(None, map_period))
    if "foxglove" in viewers:
        from icpslam.viz.foxglove_sink import FoxgloveSink  # lazy: foxglove-sdk loads only when asked for

        sinks.append(FoxgloveSink(port, map_period=map_period))
    if not sinks:
        return None
    return sinks[0] if len(sinks) == 1 else Fanout(sinks)
