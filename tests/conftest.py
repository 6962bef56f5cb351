"""Shared fixtures: one compiled scene and one jitted expert for the whole session."""

import pytest

from door_rl.sim import DoorScene


@pytest.fixture(scope="session")
def scene() -> DoorScene:
    # Tests reset the scene before use; sharing it saves recompiling the model per test.
    return DoorScene()
