"""`jawlab demo`: the main job on the sample in data/.

For now it checks the default robot (the report of `jawlab robot`); the whole chain
(synthetic session, processing, workspace, muscles, replay, Rerun recording under
--out) replaces this as those stages land.
"""

from __future__ import annotations

from replay.robot import load_robot

from .paths import DATA_DIR
from .robot_report import robot_report


def run(args) -> int:
    print(robot_report(load_robot(DATA_DIR / "robot.toml")))
    return 0
