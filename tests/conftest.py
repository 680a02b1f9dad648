"""Test set-up: offscreen rendering through EGL before anything imports MuJoCo, and shared fixtures."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"


@pytest.fixture
def scenarios_dir() -> Path:
    return SCENARIOS
