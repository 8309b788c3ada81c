"""Shared fixtures: the repository root and the shipped inputs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def point_turn_file() -> Path:
    return ROOT / "sequences" / "point_turn.yaml"


@pytest.fixture(scope="session")
def ackermann_file() -> Path:
    return ROOT / "sequences" / "ackermann.yaml"
