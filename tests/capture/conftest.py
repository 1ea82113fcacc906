"""The capture tests' reconstruction settings: the defaults of data/reconstruct.toml."""

import pytest

from capture.reconstruct import load_reconstruct_config


@pytest.fixture(scope="module")
def config():
    return load_reconstruct_config()
