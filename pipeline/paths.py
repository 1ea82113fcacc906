"""Where the configuration and sample material shipped with jawlab live."""

from pathlib import Path

#: The project's data folder (robot, controller, marker set, muscles, scenarios, sample).
DATA_DIR = Path(__file__).resolve().parent.parent / "data"
