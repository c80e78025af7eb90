"""The viewer layout of one station (a rerun blueprint), sent with the recording.

::

    ┌ raw ─────────────────────┬ features: physio | haptic | gait | hr_model | performance ┐
    │ raw physio (per channel) ├ state          │ difficulty     │ gait setpoints         ┤
    │ raw haptic (per channel) ├ subject latent | haptics (tabs)                 ┤
    │ …one group per device    ├ game events (text log)                          ┤
    └──────────────────────────┴─────────────────────────────────────────────────┘

Raw views show the last ``window_s`` seconds before the time cursor (live: the
newest data); the other views show the whole session. The time panel starts on
the ``time`` timeline, which every entity carries (see :mod:`.rerun_log`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import rerun.blueprint as rrb

from services.monitor.rerun_log import SAMPLE_TIME, TIME, RawLayout, path_part

FEATURE_FAMILIES: tuple[str, ...] = ("physio", "haptic", "gait", "hr_model", "performance")


def _recent(window_s: float) -> list[rrb.VisibleTimeRange]:
    return [
        rrb.VisibleTimeRange(
            timeline,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
        for timeline in (TIME, SAMPLE_TIME)
    ]


def _raw_views(
    device: str, channels: Sequence[str] | None, raw_layout: RawLayout, window_s: float
) -> rrb.View | rrb.Container:
    base = f"raw/{path_part(device)}"
    recent = _recent(window_s)
    if raw_layout == "channel" and channels:
        views = [
            rrb.TimeSeriesView(
                origin=f"{base}/{path_part(c)}", name=f"{device} {c}", time_ranges=recent
            )
            for c in channels
        ]
        return rrb.Vertical(*views, name=f"raw {device}")
    return rrb.TimeSeriesView(origin=base, name=f"raw {device}", time_ranges=recent)


def station_blueprint(
    station: str,
    devices: Sequence[str],
    *,
    channels: Mapping[str, Sequence[str]] | None = None,
    raw_layout: RawLayout = "channel",
    window_s: float = 10.0,
) -> rrb.Blueprint:
    """The layout of one station's recording.

    Parameters
    ----------
    station
        Station id (shown in the container names).
    devices
        Raw devices, one view group each (e.g. ``["physio", "haptic"]``).
    channels
        Channel names per device, when known: with ``raw_layout="channel"`` each
        channel gets its own plot (channels differ in units and scale). Without
        them a device gets one plot of all its channels.
    raw_layout
        How :class:`~services.monitor.rerun_log.StationLogger` lays out raw samples.
    window_s
        Seconds of raw signal shown before the time cursor.
    """
    channels = channels or {}
    raw = [_raw_views(d, channels.get(d), raw_layout, window_s) for d in devices]
    features = rrb.Tabs(
        *[
            rrb.TimeSeriesView(origin=f"features/{family}", name=f"features {family}")
            for family in FEATURE_FAMILIES
        ],
        name="features",
    )
    state = rrb.Horizontal(
        rrb.TimeSeriesView(origin="state", name="state"),
        rrb.TimeSeriesView(
            origin="/",
            contents=["+ command/difficulty/**", "+ game/difficulty"],
            name="difficulty",
        ),
        rrb.TimeSeriesView(origin="command/gait", name="gait setpoints"),
        name="state and commands",
    )
    latent = rrb.Tabs(
        rrb.TimeSeriesView(origin="sim/subject", name="subject latent"),
        rrb.TimeSeriesView(origin="haptics", name="haptics"),
        name="subject and haptics",
    )
    events = rrb.TextLogView(origin="game/events", name="game events")
    right = rrb.Vertical(features, state, latent, events, name="loop")
    root: rrb.Container
    if raw:
        root = rrb.Horizontal(
            rrb.Vertical(*raw, name="raw"), right, column_shares=[1, 1], name=f"station {station}"
        )
    else:
        root = rrb.Horizontal(right, name=f"station {station}")
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=TIME),
        auto_layout=False,
        auto_views=False,
    )


__all__ = ["FEATURE_FAMILIES", "station_blueprint"]
