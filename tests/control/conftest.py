"""Shared fixtures of the controller tests: one robot model, the paper's first task solved."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from vico.control.robot import KukaLWR4
from vico.control.simulate import initial_configuration
from vico.control.tasks import desired_task
from vico.datasets.paths import PaperCircle


@pytest.fixture(scope="session")
def robot() -> KukaLWR4:
    return KukaLWR4()


@pytest.fixture(scope="session")
def circle_start(robot: KukaLWR4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, x_d, z_d)``: the first camera pose of the paper's circle and a configuration
    solving its task exactly."""
    T = PaperCircle().sample([0.0]).poses()[0]
    x_d, z_d = desired_task(T)
    q = initial_configuration(robot, x_d, z_d, math.radians(5.0))
    return q, x_d, z_d


@pytest.fixture(scope="session")
def random_configurations(robot: KukaLWR4) -> Callable[[int, int], np.ndarray]:
    """``make(count, seed)``: seeded random configurations at least 20 deg from every limit."""

    def make(count: int, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        margin = math.radians(20.0)
        return rng.uniform(
            robot.limits.lower + margin, robot.limits.upper - margin, (count, robot.n)
        )

    return make
