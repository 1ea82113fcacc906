"""What decides a `jawlab process` run's results besides its input, without running it:

    process_settings(source, *, config=None, overrides=None, set=(), markers=None,
                     labels=None, rest=None) -> ProcessSettings

(the layers of pipeline/process_config.py over data/processing.toml, and the options), and
`provenance_fields`: what the outputs record of them and of the input's content. Apart from
pipeline.process (which re-exports them) so that a caller that only needs the settings, such
as a study deciding which inputs are up to date, does not import the processing stages.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from jawcore import provenance
from jawcore.errors import InputError

from .inputs import LoadedInput, input_kind, own_settings, parse_rest
from .paths import data_file
from .process_config import ProcessingConfig, config_file_layer, effective_config, set_layers


@dataclass(frozen=True, kw_only=True)
class ProcessSettings:
    """What decides a run's results besides its input: the effective processing settings and the
    options. `document()` is all of it as plain data; `digest()` its sha256 (a study's key)."""

    config: ProcessingConfig
    markers: Path | None
    labels: Path | None
    rest: tuple[float, float] | str | None
    session: bool = False

    def document(self) -> dict:
        """processing: every setting by name; processing_layers: where they came from; markers,
        labels: the files' paths and content hashes (None: not given); rest: as given; for a
        session folder, reconstruct: data/reconstruct.toml (its markers are reconstructed)."""
        def file(path):
            return None if path is None else {"path": str(path), "sha256": hashlib.sha256(
                Path(path).read_bytes()).hexdigest()}
        doc = {"processing": self.config.values(), "processing_layers": list(self.config.layers),
               "markers": file(self.markers), "labels": file(self.labels),
               "rest": list(self.rest) if isinstance(self.rest, tuple) else self.rest}
        if self.session:
            from jawcore.settings import read_toml

            doc["reconstruct"] = read_toml(data_file("reconstruct.toml"), "reconstruction TOML file")
        from jawcore.atomic import final_text

        return json.loads(final_text(json.dumps(doc)))  # an input inside a set being written: by its final path

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.document(), sort_keys=True).encode()).hexdigest()



def _check_file(path, option: str) -> Path | None:
    if path is None:
        return None
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{option} {path}: no such file")
    return path


def process_settings(source: str | Path | None, *, config: str | Path | None = None,
                     overrides: Mapping | None = None, set: Iterable[str] = (), markers: str | Path | None = None,
                     labels: str | Path | None = None, rest=None) -> ProcessSettings:
    """The effective settings of `process(source, ...)` with these options, without running it
    (reads only settings files: a session's session.toml, a markers.parquet's metadata).
    `source` None: the settings without a recording's own table."""
    layers = []
    if config is not None:
        layers.append(config_file_layer(_check_file(config, "--config")))
    if source is not None:
        layers.append(own_settings(source))
    if overrides:
        layers.append(("overrides", overrides))
    layers += set_layers(set)
    effective = effective_config(layers)
    markers, labels = _check_file(markers, "--markers"), _check_file(labels, "--labels")
    if markers is not None:
        from capture.markerset import load_marker_set

        load_marker_set(markers)  # checked now, before any work
    if labels is not None:
        from capture.c3d import load_label_mapping

        load_label_mapping(labels)
    return ProcessSettings(config=effective, markers=markers, labels=labels, rest=parse_rest(rest),
                           session=source is not None and input_kind(source) == "session")


# --- the stages -------------------------------------------------------------------------------

def provenance_fields(source, settings: ProcessSettings, config: str | Path | None = None) -> dict:
    """What process's outputs record besides the run (jawcore.provenance.scope's fields): the
    settings in full and the content of the input and of the files named by the options. A
    study's resume key is made of the same (pipeline.study_jobs.current_key)."""
    files = [] if isinstance(source, LoadedInput) else [
        source, *(p for p in (settings.markers, settings.labels, config) if p is not None)]
    return {"settings": settings.document(), "inputs": provenance.inputs(*files)}
