"""What `jawlab process` writes and prints: the output files with their metadata (units,
conventions, the effective settings, the warnings) and the report a user reads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture.markerset import marker_set_toml

from . import anatomy, jaw, tables, workspace


def _common_metadata(result) -> dict[str, str]:
    """What every output file carries: where it came from, the settings, the warnings."""
    loaded = result.input
    return {
        "source": loaded.source,
        "marker_set_source": loaded.marker_set_source,
        "processing_settings": result.settings.toml(),
        "processing_layers": json.dumps(list(result.settings.layers)),
        "rest_origin": result.jaw.rest_segment.origin,
        "rest_rms_mm": f"{result.jaw.rest_rms_m * 1e3:.4g}",
        "warnings": json.dumps(list(result.warnings)),
    }


def frame_statement(result) -> str:
    """Where the pose's frame comes from, in one line (anatomical, or the clusters' own)."""
    frame = result.jaw.frame
    if frame is not None:
        return anatomy.statement(frame, loaded_source(result))
    ms = result.marker_set
    return (f"no anatomical frame: the marker set ({loaded_source(result)}) gives no positions, so the jaw pose is "
            f"the mandible cluster's frame in the skull cluster's, from rest, with the capture's axes as the rest "
            f"frames saw them (x, y, z are not anterior, left, superior), about {ms.reference_name}; no muscle "
            f"lengths (their attachments need the anatomical frame)")


def pose_metadata(result, smoothed: bool) -> dict[str, str]:
    ms, motion = result.marker_set, result.jaw
    frame = motion.frame
    rest_times = motion.time_s[motion.rest]
    if frame is not None:
        expected = json.dumps({
            "layout": frame.layout, "marker_rms_mm": round(frame.marker_rms_m * 1e3, 4),
            "tilt_deg": round(float(np.degrees(frame.tilt_rad)), 4),
            "shift_mm": round(frame.shift_m * 1e3, 4),
            **{c: round(float(v[0]), 4) for c, v in tables.pose_to_columns(frame.expected_rms[None]).items()},
        })
    else:
        expected = json.dumps({"layout": "none"})
    return {
        **_common_metadata(result),
        "convention": (jaw.CONVENTION if frame is not None else jaw.CLUSTER_CONVENTION).replace(
            "REFERENCE", ms.reference_name),
        "reference_point_mm": json.dumps([round(float(v) * 1e3, 4) for v in result.bodies.templates.reference_point]),
        "reference_name": ms.reference_name,
        "euler": "xyz extrinsic (scipy from_euler('xyz')), R = Rz Ry Rx",
        "ry_sign": workspace.SIGN_NOTE,
        "rest_segment_s": json.dumps([float(rest_times[0]), float(rest_times[-1])]),
        "templates": "each body's markers from the rest segment's mean shape, placed by a rigid fit of the "
                     f"marker set's positions (layout {ms.layout}; fit RMS "
                     f"{result.bodies.templates.anatomy_rms_m * 1e3:.2f} mm)",
        "anatomical_frame": frame_statement(result),
        "anatomical_frame_expected_rms": expected,
        "rate_hz": f"{motion.rate_hz:.9g}",
        "missing": json.dumps(motion.missing),
        "smoothing": motion.smoothing if smoothed else "none (raw)",
        "chewing_hz": f"{motion.chewing_hz:.4g}",
    }


def loaded_source(result) -> str:
    return result.input.marker_set_source or "marker set"


def write_outputs(result, folder: Path) -> list[Path]:
    """Write the five result files into `folder` (a ResultSet's staging root); returns their paths."""
    from .process import OUTPUT_FILES

    folder, loaded = Path(folder), result.input
    paths = [folder / name for name in OUTPUT_FILES]
    fill = result.bodies.filled
    dropped = result.bodies.dropped
    tables.write_markers(paths[0], loaded.markers, {
        **_common_metadata(result),
        "marker_set": json.dumps(list(loaded.marker_set.names)),
        # the whole marker set (reused when this file is processed again) and where it came from
        "marker_set_toml": marker_set_toml(loaded.marker_set, f"marker set of {loaded.source}"),
        "rest_s": json.dumps([result.jaw.rest_segment.start_s, result.jaw.rest_segment.duration_s]),
        "processing": json.dumps(loaded.settings),  # the recording's own [processing], reused likewise
        "events": json.dumps([[e.label, e.time_s] for e in loaded.events]),
        "ignored_markers": json.dumps(list(loaded.ignored)),
        "gaps": json.dumps(fill.summary()),
        # a session's: per marker and camera, the frames whose view was down-weighted or dropped, and why
        "views": json.dumps(loaded.reconstruction.report_lines() if loaded.reconstruction is not None else []),
        "dropped": json.dumps({n: int(c) for n, c in zip(loaded.marker_set.names, dropped.sum(axis=0)) if c}),
        "note": "positions as reconstructed or read (NaN where not seen); the jaw pose used them after "
                "dropping those at odds with their body's shape ('dropped', frames per marker) and filling gaps",
    })
    tables.write_jaw_pose(paths[1], result.jaw.time_s, result.jaw.pose_raw, pose_metadata(result, False))
    tables.write_jaw_pose(paths[2], result.jaw.time_s, result.jaw.pose, pose_metadata(result, True))
    tables.write_workspace_csv(paths[3], result.workspace)
    m = result.muscles
    if m is None:
        return paths[:4]
    fits = {name: {"method": "a harmonic series per chewing cycle, fundamental 1/period",
                   "harmonics": f.harmonics, "r2": f.r2, "r2_cycles": f.r2_cycles.tolist(),
                   "cycle_starts_s": f.starts_s.tolist(), "cycle_periods_s": f.periods_s.tolist(),
                   "coefficients_mm": (f.coefficients * 1e3).tolist(),
                   "coefficients": "[mean, cos 1..K, sin 1..K] per cycle",
                   "single_series": {"frequency_hz": g.frequency_hz, "r2": g.r2}}
            for name, f, g in zip(m.muscle_set.muscle_names, m.fits, m.global_fits)}
    tables.write_muscles(paths[4], result.jaw.time_s, m.muscle_set.muscle_names, m.lengths, {
        **_common_metadata(result),
        "attachments": m.muscle_set.source,
        "length": "straight line origin (skull) to insertion (mandible); a muscle is the mean of its parts",
        "pose": m.pose_used,
        "harmonic_fits": json.dumps(fits),
        "largest_change": json.dumps(m.largest_change),
    })
    return paths


def report_lines(result) -> list[str]:
    """What a user reads after `jawlab process`: input, rest, gaps, missing poses, smoothing,
    warnings, workspace, muscles."""
    loaded, motion, bodies = result.input, result.jaw, result.bodies
    ms = loaded.marker_set
    seg = motion.rest_segment
    lines = [f"{loaded.source}: {loaded.markers.n_frames} frames at {motion.rate_hz:g} Hz, "
             f"{len(ms)} markers ({loaded.marker_set_source or 'marker set'})",
             f"rest segment {seg.start_s:.3f}-{seg.start_s + seg.duration_s:.3f} s ({int(motion.rest.sum())} frames), "
             f"from {seg.origin}" + (f"; at rest, the markers fit one rigid shape to {motion.rest_rms_m * 1e3:.3f} mm "
                                     f"RMS (worst frame)" if np.isfinite(motion.rest_rms_m) else "")]
    if loaded.ignored:
        lines.append(f"markers of the input not in the marker set, ignored: {', '.join(loaded.ignored)}")
    if len(result.settings.layers):
        lines.append("settings: data/processing.toml + " + " + ".join(result.settings.layers))
    lines.append(frame_statement(result))
    if bodies.dropped.any():
        counts = bodies.dropped.sum(axis=0)
        lines.append("dropped as at odds with their body's shape (a wrong label?): " + ", ".join(
            f"{n} {c} frames" for n, c in zip(ms.names, counts) if c))
    lines += [f"gaps: {line}" for line in bodies.filled.summary()]
    rejected = bodies.poses.skull_rejected | bodies.poses.mandible_rejected
    for t0, t1, count in motion.missing:
        a, b = np.searchsorted(motion.time_s, [t0, t1])
        why = ("markers at odds with the body's shape (a wrong label?)" if rejected[a:b + 1].all()
               else "too few skull or mandible markers (seen, or left after dropping those at odds with "
                    "their body's shape)" if not rejected[a:b + 1].any()
               else "too few markers, or markers at odds with the body's shape")
        lines.append(f"no jaw pose from {t0:.3f} to {t1:.3f} s ({count} frames): {why}")
    if loaded.reconstruction is not None:  # a session: how each view of each marker was weighed
        lines += loaded.reconstruction.report_lines()
    lines.append(f"chewing frequency found in the data: {motion.chewing_hz:.2f} Hz")
    lines.append(f"smoothing: {motion.smoothing}")
    lines += [f"warning: {w}" for w in result.warnings]
    lines.append(workspace.format_table(result.workspace, "Jaw workspace (smoothed pose; workspace.csv)"))
    if result.warnings:  # the smoothing may have flattened the chewing: show what it removed
        lines.append(workspace.format_table(workspace.workspace(motion.pose_raw), "Jaw workspace of the raw pose, "
                                            "for comparison (not written)"))
    m = result.muscles
    if m is None:
        return lines
    n_cycles = len(m.fits[0].starts_s) if m.fits else 0
    lines.append(f"muscle lengths, a {m.fits[0].harmonics if m.fits else 0}-harmonic series per chewing "
                 f"cycle ({n_cycles} cycles), beside one series at {motion.chewing_hz:.3f} Hz:")
    for name, fit, single, change in zip(m.muscle_set.muscle_names, m.fits, m.global_fits, m.changes):
        lines.append(f"  {name:<24} rest {change['rest_mm']:6.2f} mm, range {change['range_mm']:5.2f} mm "
                     f"({change['range_pct']:4.1f} %), R^2 per cycle {fit.r2:.4f}, single series {single.r2:.4f}")
    big = m.largest_change
    lines.append(f"largest length change: {big['muscle']} ({big['range_mm']:.2f} mm, {big['range_pct']:.1f} %)")
    return lines
