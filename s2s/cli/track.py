"""``s2s track …``: inspect and draw tracks, and convert GPS polylines into track files."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from s2s.cli.common import JsonOpt, console, emit, png_out, state

app = typer.Typer(help="Inspect, draw and convert race tracks.", no_args_is_help=True)


@app.command()
def show(
    ctx: typer.Context,
    track: Annotated[str, typer.Argument(help="putnam, or a track file (.json, .csv).")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Write a PNG of the track here.")] = None,
    ice_patches: Annotated[int, typer.Option("--ice-patches", help="Draw this many ice patches.")] = 0,
    json_flag: JsonOpt = False,
) -> None:
    """Length, corners and the reference lap of a track; with --out, a drawing of it."""
    from s2s.core.sim import SurfaceTypes
    from s2s.core.track.ice import IcePatchConfig, ice_sites
    from s2s.core.track.io import load_track
    from s2s.core.track.speed import SpeedProfileConfig, lap_time, speed_profile
    from s2s.core.transfer.ice import ice_surface_map
    from s2s.core.transfer.outputs import plot_paths

    s = state(ctx, json_flag)
    out = png_out(out) if out is not None else None
    loaded = load_track(track)
    v = loaded.v_ref if loaded.v_ref is not None else speed_profile(loaded, SpeedProfileConfig())
    turns = loaded.turns()
    sites = ice_sites(loaded, ice_patches, IcePatchConfig())
    if out is not None:
        surface = ice_surface_map(loaded, sites, IcePatchConfig(), SurfaceTypes())
        plot_paths(loaded, sites, surface, [], f"{loaded.name}: {loaded.length:.0f} m, {len(turns)} corners", out)
    summary = {
        "name": loaded.name, "length_m": round(loaded.length, 2), "closed": loaded.closed,
        # The turning sense of a lap; an open track (a stretch of road) has none.
        "direction": ("clockwise" if loaded.clockwise else "counter-clockwise") if loaded.closed else None,
        "points": len(loaded.xy),
        "corners": [{"n": k, "apex_m": round(t.apex_m, 1), "direction": t.direction,
                     "angle_deg": round(math.degrees(t.angle_rad), 1),
                     "min_radius_m": round(t.min_radius_m, 1)} for k, t in enumerate(turns, start=1)],
        "reference_lap_s": round(lap_time(loaded, v), 2), "max_speed_mps": round(float(v.max()), 2),
        "ice_sites": [{"s0_m": round(x.s0, 1), "s1_m": round(x.s1, 1), "corner": x.turn + 1, "kind": x.kind}
                      for x in sites],
        "png": str(out) if out else None,
    }
    emit(s, summary, lambda: console().print(
        f"{loaded.name}: {loaded.length:.1f} m, "
        f"{'closed, ' + summary['direction'] if loaded.closed else 'open'}, "
        f"{len(turns)} corners ({''.join(t.direction for t in turns)}); reference lap {summary['reference_lap_s']} s, "
        f"top speed {summary['max_speed_mps']} m/s" + (f"; drawn to {out}" if out else "")))


@app.command("import-zaggy")
def import_zaggy(
    ctx: typer.Context,
    source: Annotated[Path, typer.Argument(help="A zaggyai/track_data JSON file (lat/lon in 1e-7 degrees).")],
    out: Annotated[Path, typer.Option("--out", help="Track file to write (s2s.track/1 JSON).")],
    name: Annotated[str, typer.Option("--name", help="Track name.")] = "",
    drop: Annotated[Optional[list[str]], typer.Option(
        "--drop", help="Leave out source points FIRST-LAST (inclusive, 0-based); repeatable.")] = None,
    half_width: Annotated[float, typer.Option("--half-width", help="Assumed half-width each side, m.")] = 4.5,
    json_flag: JsonOpt = False,
) -> None:
    """Convert a GPS polyline into a track file: local metres, smoothing spline, 1 m spacing."""
    from s2s.core.errors import ConfigError
    from s2s.core.track.io import save_track
    from s2s.core.track.zaggy import PolylineConversion, convert

    s = state(ctx, json_flag)
    ranges = []
    for item in drop or []:
        first, _, last = item.partition("-")
        if not (first.isdigit() and last.isdigit()):
            raise ConfigError(f"--drop {item!r}: use FIRST-LAST, e.g. 4-36")
        ranges.append((int(first), int(last)))
    layout = PolylineConversion(name=name or source.stem.split(".")[0], drop=tuple(ranges), half_width_m=half_width)
    track = convert(source, layout)
    save_track(track, out)
    emit(s, {"name": track.name, "length_m": round(track.length, 2), "points": len(track.xy), "out": str(out)},
         lambda: console().print(f"wrote {out}: {track.name}, {track.length:.1f} m, {len(track.xy)} points"))


@app.command("import-lap")
def import_lap(
    ctx: typer.Context,
    source: Annotated[Path, typer.Argument(
        help="Telemetry: .csv (units in parentheses, e.g. x(m)), .parquet or .mcap (JSON messages).")],
    out: Annotated[Path, typer.Option("--out", help="Track file to write (s2s.track/1 JSON).")],
    lap: Annotated[Optional[int], typer.Option("--lap", help="Lap to take (0-based); default the fastest.")] = None,
    start: Annotated[Optional[str], typer.Option(
        "--start", help="Start line through the drive's point nearest X,Y (m); default its fastest point.")] = None,
    column: Annotated[Optional[list[str]], typer.Option(
        "--column", help="ROLE=NAME: the column holding time, x, y, speed, vx or vy; repeatable.")] = None,
    topic: Annotated[str, typer.Option("--topic", help="An MCAP file's topic to read.")] = "",
    width: Annotated[Optional[float], typer.Option("--width", help="Track width (m), split evenly.")] = None,
    w_left: Annotated[Optional[float], typer.Option("--w-left", help="Centre-line to left edge (m).")] = None,
    w_right: Annotated[Optional[float], typer.Option("--w-right", help="Centre-line to right edge (m).")] = None,
    bounds: Annotated[Optional[tuple[Path, Path]], typer.Option(
        "--bounds", help="Widths from two boundary files (x, y CSV; inner and outer, either order).")] = None,
    name: Annotated[str, typer.Option("--name", help="Track name; default the file's stem.")] = "",
    json_flag: JsonOpt = False,
) -> None:
    """Turn a recorded drive into a track: split it into laps, take the fastest complete one (or --lap),
    its path as the centre-line and its speed as the reference lap."""
    from s2s.core.telemetry.laps import choose_lap, gate_at, split_laps
    from s2s.core.telemetry.table import ColumnMap, read_telemetry
    from s2s.core.track.bounds import Bounds
    from s2s.core.track.io import save_track
    from s2s.core.track.recorded import lap_rows, lap_track, path_offsets

    s = state(ctx, json_flag)
    cfg = _lap_conversion(width, w_left, w_right, bounds is not None)
    edges = Bounds.read(*bounds) if bounds else None
    drive = read_telemetry(source, ColumnMap(_pairs(column or [], "--column"), topic))
    gate = gate_at(drive, _point(start) if start else None)
    laps = split_laps(drive, gate)
    chosen = choose_lap(laps, drive, lap)
    track = lap_track(drive, chosen, gate, cfg, name or source.stem.split(".")[0], edges)
    offsets = path_offsets(track, drive, chosen)
    rows = lap_rows(drive, laps, gate, cfg)
    save_track(track, out)  # last: a refused input writes nothing
    summary = {"out": str(out), "name": track.name, "length_m": round(track.length, 2), "lap": chosen.index,
               "laps": rows, "max_offset_m": round(float(offsets.max()), 3),
               "mean_offset_m": round(float(offsets.mean()), 3)}
    emit(s, summary, lambda: _print_laps(summary))


@app.command("import-xy")
def import_xy(
    ctx: typer.Context,
    source: Annotated[Path, typer.Argument(help="A centre-line: CSV of x, y in metres, one point per row.")],
    out: Annotated[Path, typer.Option("--out", help="Track file to write (s2s.track/1 JSON).")],
    open_track: Annotated[bool, typer.Option("--open", help="A stretch of road, not a lap (default: a lap "
                                                           "when the ends meet).")] = False,
    width: Annotated[Optional[float], typer.Option("--width", help="Track width (m), split evenly.")] = None,
    w_left: Annotated[Optional[float], typer.Option("--w-left", help="Centre-line to left edge (m).")] = None,
    w_right: Annotated[Optional[float], typer.Option("--w-right", help="Centre-line to right edge (m).")] = None,
    bounds: Annotated[Optional[tuple[Path, Path]], typer.Option(
        "--bounds", help="Widths from two boundary files (x, y CSV; either order).")] = None,
    knots: Annotated[float, typer.Option("--knot-spacing", help="Spline knot spacing (m).")] = 3.0,
    name: Annotated[str, typer.Option("--name", help="Track name; default the file's stem.")] = "",
    json_flag: JsonOpt = False,
) -> None:
    """Turn a metric x/y centre-line into a track file: fitted, resampled every metre, widths given or from
    boundaries; its reference lap is computed when deployed."""
    from s2s.core.track.bounds import Bounds, read_polyline
    from s2s.core.track.io import save_track
    from s2s.core.track.recorded import polyline_track

    s = state(ctx, json_flag)
    cfg = _lap_conversion(width, w_left, w_right, bounds is not None).replace(knot_spacing_m=knots)
    edges = Bounds.read(*bounds) if bounds else None
    track = polyline_track(read_polyline(source), str(source), cfg, name or source.stem.split(".")[0],
                           False if open_track else None, edges)
    save_track(track, out)
    emit(s, {"out": str(out), "name": track.name, "length_m": round(track.length, 2), "closed": track.closed,
             "points": len(track.xy)},
         lambda: console().print(f"wrote {out}: {track.name}, {track.length:.1f} m, "
                                 f"{'closed' if track.closed else 'open'}, {len(track.xy)} points"))


def _lap_conversion(width: float | None, w_left: float | None, w_right: float | None, bounds: bool):
    from s2s.core.errors import ConfigError
    from s2s.core.track.recorded import LapConversion

    if bounds and (width, w_left, w_right) != (None, None, None):
        raise ConfigError("--bounds gives the widths: leave out --width, --w-left and --w-right")
    if width is not None and (w_left is not None or w_right is not None):
        raise ConfigError("--width sets both sides: leave out --w-left and --w-right, or give those two")
    if width is not None:
        w_left = w_right = width / 2
    sides = {key: value for key, value in (("w_left_m", w_left), ("w_right_m", w_right)) if value is not None}
    bad = [f"{key} = {value:g}" for key, value in sides.items() if not value > 0]
    if bad:
        raise ConfigError(f"track widths must be positive: {', '.join(bad)}")
    return LapConversion(**sides)


def _pairs(items: list[str], flag: str) -> dict[str, str]:
    from s2s.core.errors import ConfigError

    pairs = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigError(f"{flag} {item!r}: use ROLE=NAME, e.g. time=timestamp")
        pairs[key.strip()] = value.strip()
    return pairs


def _point(text: str) -> tuple[float, float]:
    from s2s.core.errors import ConfigError

    parts = text.split(",")
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--start {text!r}: use X,Y in metres, e.g. 120.5,-40") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"--start {text!r}: X and Y must be finite")
    return x, y


def _print_laps(summary: dict) -> None:
    from rich.table import Table

    table = Table("lap", "time (s)", "length (m)", "top (m/s)", "mean (m/s)", "peak lateral (m/s²)")
    for row in summary["laps"]:
        mark = " *" if row["lap"] == summary["lap"] else ""
        table.add_row(f"{row['lap']}{mark}", f"{row['time_s']:.2f}", f"{row['length_m']:.1f}",
                      f"{row['top_speed_mps']:.1f}", f"{row['mean_speed_mps']:.1f}",
                      "—" if row["peak_lateral_mps2"] is None else f"{row['peak_lateral_mps2']:.2f}")
    console().print(table)
    console().print(f"wrote {summary['out']}: {summary['name']}, {summary['length_m']:.1f} m from lap "
                    f"{summary['lap']} (* above); the centre-line keeps within {summary['max_offset_m']:.2f} m of "
                    f"the driven line (mean {summary['mean_offset_m']:.2f} m)")
