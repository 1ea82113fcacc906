"""Where the configuration and sample material shipped with jawlab live."""

from pathlib import Path

#: The project's data folder (robot, controller, marker set, muscles, scenarios, sample).
DATA_DIR = Path(__file__).resolve().parent.parent / "data"

#: The nominal marker layout: the marker set of a session that names none, and of a C3D file.
DEFAULT_MARKER_SET = DATA_DIR / "markers.toml"
