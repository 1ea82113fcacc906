"""The processing settings: data/processing.toml, the one source of their defaults, and the
user's layers over it.

Layers, in this order (each later one wins; docs/processing.md):
  1. data/processing.toml (shipped; every key, every default);
  2. `--config FILE` (a processing TOML of the same tables);
  3. the recording's own [processing] table (a session's session.toml, or the table a
     markers.parquet recorded when it was processed);
  4. `overrides` (a nested dict, from Python) and `--set TABLE.KEY=VALUE` (command line).
Every layer goes through `jawcore.settings.layer`: a key the shipped file lacks, or a value
where a table belongs, is one error line naming that layer, with a suggestion. The merged
document is then read with every key required (`ProcessingConfig` has no defaults), and
each value is checked after the layer that set it, so an error names the right file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from jawcore.paths import data_file
from jawcore.settings import Section, assignment, dumps, layer, read_toml

DEFAULT_PATH = data_file("processing.toml")
#: Tables whose keys are data (marker name -> label), not settings.
OPEN_TABLES = ("c3d.labels",)


@dataclass(frozen=True, kw_only=True)
class ProcessingConfig:
    """The effective processing settings, SI-free as in the file (s, mm, Hz, samples).

    Built only by `config_from_document` from a complete document (no defaults here).
    `document` is that document (what `--show-config` prints and the outputs record);
    `layers` names where each layer over the shipped file came from, in order.
    """

    rest_start_s: float
    rest_duration_s: float
    rest_check: bool
    rest_max_rms_mm: float
    rest_event: str
    max_interpolated_s: float
    interpolation: str
    rigid_fill: bool
    max_donors: int
    max_donor_sd_mm: float
    max_edge_jump_mm: float
    max_donor_residual_mm: float
    max_fit_residual_mm: float
    filled_weight: float
    filter_method: str
    window_samples: int
    paper_window_samples: int
    max_attenuation: float
    chewing_band_hz: tuple[float, float]
    butterworth_cutoff_hz: float
    butterworth_order: int
    harmonics: int
    muscle_pose: str
    muscle_lowpass_hz: float
    muscle_lowpass_order: int
    cycle_threshold: float
    c3d_labels: dict[str, str]
    document: dict = field(repr=False, compare=False)
    layers: tuple[str, ...] = field(compare=False)

    def toml(self) -> str:
        """The effective settings as processing.toml text, headed by the layers they came from."""
        head = [f"# {DEFAULT_PATH}"] + [f"#  + {source}" for source in self.layers]
        return "\n".join(head) + "\n" + dumps(self.document)

    def values(self) -> dict:
        """Every setting by its field name (plain JSON types), without the document and layers."""
        return {f.name: (list(v) if isinstance(v, tuple) else v) for f in dataclasses.fields(self)
                if f.name not in ("document", "layers") for v in [getattr(self, f.name)]}

    def digest(self) -> str:
        """sha256 of the effective settings (canonical JSON): equal settings, equal digest."""
        return hashlib.sha256(json.dumps(self.document, sort_keys=True).encode()).hexdigest()


def shipped_document() -> dict:
    """data/processing.toml as a document."""
    return read_toml(DEFAULT_PATH, "processing TOML file")


def config_from_document(doc: Mapping, source: str | Path, layers: Sequence[str] = ()) -> ProcessingConfig:
    """Read a complete processing document strictly (every key required, ranges checked);
    errors name `source`."""
    top = Section(source, doc)
    rest, gaps, bodies = top.section("rest"), top.section("gaps"), top.section("bodies")
    filt, muscles, c3d = top.section("filter"), top.section("muscles"), top.section("c3d")
    butter = filt.section("butterworth")
    band = filt.numbers("chewing_band_hz", length=2, low=0)
    if not 0 < band[0] < band[1]:
        raise filt.fail("chewing_band_hz", f"must be [low, high] Hz with 0 < low < high, got {band}")
    config = ProcessingConfig(
        rest_start_s=rest.number("start_s", low=0),
        rest_duration_s=rest.number("duration_s", low=0, low_open=True),
        rest_check=rest.boolean("check"),
        rest_max_rms_mm=rest.number("max_rms_mm", low=0, low_open=True),
        rest_event=rest.string("event"),
        max_interpolated_s=gaps.number("max_interpolated_s", low=0),
        interpolation=gaps.string("interpolation", choices=("cubic", "pchip", "linear")),
        rigid_fill=gaps.boolean("rigid_fill"),
        max_donors=gaps.integer("max_donors", low=3),
        max_donor_sd_mm=gaps.number("max_donor_sd_mm", low=0, low_open=True),
        max_edge_jump_mm=gaps.number("max_edge_jump_mm", low=0, low_open=True),
        max_donor_residual_mm=gaps.number("max_donor_residual_mm", low=0, low_open=True),
        max_fit_residual_mm=bodies.number("max_fit_residual_mm", low=0, low_open=True),
        filled_weight=bodies.number("filled_weight", low=0, low_open=True, high=1),
        filter_method=filt.string("method", choices=("moving_average", "butterworth")),
        window_samples=filt.integer("window_samples", low=1),
        paper_window_samples=filt.integer("paper_window_samples", low=1),
        max_attenuation=filt.number("max_attenuation", low=0, high=1),
        chewing_band_hz=(band[0], band[1]),
        butterworth_cutoff_hz=butter.number("cutoff_hz", low=0, low_open=True),
        butterworth_order=butter.integer("order", low=1),
        harmonics=muscles.integer("harmonics", low=1),
        muscle_pose=muscles.string("pose", choices=("raw", "lowpass", "smoothed")),
        muscle_lowpass_hz=muscles.number("lowpass_hz", low=0, low_open=True),
        muscle_lowpass_order=muscles.integer("lowpass_order", low=1),
        cycle_threshold=muscles.number("cycle_threshold", low=0, high=1, low_open=True, high_open=True),
        c3d_labels=c3d.mapping("labels", str),
        document=json.loads(json.dumps(doc)),  # a plain deep copy
        layers=tuple(layers),
    )
    top.finish()
    return config


def apply_layer(config: ProcessingConfig, table: Mapping | None, source: str | Path) -> ProcessingConfig:
    """`config` with one more layer (processing.toml's tables) over it, checked; errors name `source`."""
    if not table:
        return config
    merged = layer(config.document, table, str(source), open_tables=OPEN_TABLES)
    return config_from_document(merged, source, (*config.layers, str(source)))


def effective_config(layers: Iterable[tuple[str, Mapping | None]] = ()) -> ProcessingConfig:
    """The shipped settings with `layers` ((source, table) pairs, in order) over them."""
    config = config_from_document(shipped_document(), DEFAULT_PATH)
    for source, table in layers:
        config = apply_layer(config, table, source)
    return config


def config_file_layer(path: str | Path, option: str = "--config") -> tuple[str, dict]:
    """A `--config FILE` as a layer (source, table)."""
    return f"{option} {path}", read_toml(path, "processing TOML file")


def set_layers(assignments: Iterable[str], option: str = "--set") -> list[tuple[str, dict]]:
    """`--set TABLE.KEY=VALUE` items as layers, one each, so an error names the one at fault."""
    return [(f"{option} {text}", assignment(text, option)) for text in assignments]


def load_processing_config(path: str | Path | None = None) -> ProcessingConfig:
    """The shipped settings, or `path` (a processing TOML) layered over them."""
    return effective_config([config_file_layer(path)] if path is not None else [])


def with_overrides(config: ProcessingConfig, doc: Mapping | None, source: str | Path) -> ProcessingConfig:
    """`config` with a recording's own [processing] table (or any such table) over it."""
    return apply_layer(config, doc, source)
