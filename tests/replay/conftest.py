"""The replay tests' robot and control settings: the defaults of data/."""

import pytest

from replay.control import load_control
from replay.robot import load_robot


@pytest.fixture(scope="module")
def robot():
    return load_robot()


@pytest.fixture(scope="module")
def settings():
    return load_control()
