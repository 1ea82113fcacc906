"""The skull and mandible fits weigh their markers by the capture's confidence (issue 16, item 4).

Ground truth: the marker set's nominal markers carried by known skull and mandible motions.
One forehead marker is biased by 1 mm outside the rest segment, as a view cut by an eyebrow
drags it, and the capture down-weights it (confidence 0.1). The skull's rotation against the truth,
with that confidence and with every marker at 1 (what `process` did before it used the
confidence): a weight reduces a biased marker's pull, it does not remove it (weighted least
squares), and with three markers the rotation about the line through the other two is the
third's alone.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from capture.markerset import load_marker_set
from capture.trajectories import MarkerTrajectories
from jawcore.paths import data_file
from pipeline.inputs import in_memory
from pipeline.process import run_stages
from pipeline.process_config import load_processing_config

RATE_HZ, SECONDS, REST_S = 100.0, 2.0, 0.5
WEIGHT = 0.1


def _marker_set(fourth_skull_marker: bool):
    """The shipped marker set, or with a fourth skull marker above the forehead triangle."""
    ms = load_marker_set(data_file("markers.toml"))
    if not fourth_skull_marker:
        return ms
    top = ms.positions[ms.index("skull")].mean(axis=0) + [0.0, 0.0, 0.03]
    return replace(ms, names=ms.names + ("forehead_top",), bodies=ms.bodies + ("skull",),
                   positions=np.vstack([ms.positions, top]), diameters=np.append(ms.diameters, ms.diameters[0]))


def _truth(ms):
    """Marker positions (F, M, 3) m and the skull's world rotations (F, 3, 3)."""
    time_s = np.arange(int(SECONDS * RATE_HZ)) / RATE_HZ
    moving = np.clip((time_s - REST_S) / (SECONDS - REST_S), 0, 1)
    skull = Rotation.from_rotvec(np.outer(np.sin(np.pi * moving), np.radians([2.0, -3.0, 1.5])))
    opening = Rotation.from_rotvec(np.outer(np.sin(2 * np.pi * moving) ** 2, np.radians([12.0, 0.0, 1.0])))
    shift = np.outer(np.sin(np.pi * moving), [0.004, -0.002, 0.003])
    on_mandible = np.array([b == "mandible" for b in ms.bodies])
    pos = np.empty((time_s.size, len(ms.names), 3))
    pos[:, ~on_mandible] = np.einsum("fij,mj->fmi", skull.as_matrix(), ms.positions[~on_mandible])
    pos[:, on_mandible] = np.einsum("fij,mj->fmi", (skull * opening).as_matrix(), ms.positions[on_mandible])
    return time_s, pos + shift[:, None], skull.as_matrix()


def _skull_tilt_deg(confidence: np.ndarray, positions: np.ndarray, ms, time_s, skull_R) -> float:
    """RMS angle (deg) between the fitted and the true skull rotation, both relative to frame 0."""
    config = load_processing_config()
    traj = MarkerTrajectories(ms.names, time_s, positions, confidence=confidence)
    result = run_stages(in_memory(traj, ms, "fit weights", rest=(0.0, REST_S), config=config), config)
    fit = result.bodies.poses.skull_R
    rel_fit = np.einsum("fij,kj->fik", fit, fit[0])
    rel_true = np.einsum("fij,kj->fik", skull_R, skull_R[0])
    error = Rotation.from_matrix(np.einsum("fji,fjk->fik", rel_true, rel_fit)).magnitude()
    return float(np.degrees(np.sqrt(np.mean(error ** 2))))


def _tilts(fourth_skull_marker: bool) -> tuple[float, float, float]:
    """Skull tilt RMS (deg): clean, biased and unweighted, biased and weighted."""
    ms = _marker_set(fourth_skull_marker)
    time_s, pos, skull_R = _truth(ms)
    biased = pos.copy()
    k = ms.names.index("forehead_left")
    after_rest = time_s >= REST_S
    biased[after_rest, k] += [0.0, 0.0, 0.001]             # 1 mm up, in the world
    confidence = np.ones(pos.shape[:2])
    confidence[after_rest, k] = WEIGHT                      # the capture down-weighted its views
    tilts = (_skull_tilt_deg(confidence, pos, ms, time_s, skull_R),
             _skull_tilt_deg(np.ones(pos.shape[:2]), biased, ms, time_s, skull_R),
             _skull_tilt_deg(confidence, biased, ms, time_s, skull_R))
    print(f"{len(ms.index('skull'))} skull markers: skull tilt RMS clean {tilts[0]:.4f} deg, "
          f"biased marker at weight 1 {tilts[1]:.4f} deg, at its confidence {WEIGHT} {tilts[2]:.4f} deg")
    return tilts


def test_a_down_weighted_biased_marker_no_longer_tilts_a_four_marker_skull():
    clean, before, after = _tilts(fourth_skull_marker=True)
    assert clean < 1e-6                  # exact markers: the fit is exact either way
    assert before > 0.3                  # the bias tilts the unweighted fit (measured 0.452 deg)
    assert after < 0.23                  # weighted: measured 0.155 deg (0.050 at weight 0.01)


def test_three_markers_leave_the_rotation_about_the_other_two_to_the_third():
    """With three markers, the rotation about the line through two of them is fixed by the
    third alone, whatever its weight: the weighting removes the rest of its pull only."""
    clean, before, after = _tilts(fourth_skull_marker=False)
    assert clean < 1e-6
    assert before > 0.4                  # measured 0.554 deg
    assert after < 0.46                  # measured 0.306 deg (0.262 at weight 0.01: the rotation about the other two's line stays)
