import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")
# the engine a test asserts must not depend on whether the kernel happens to be compiled yet
# (tests/simulator/test_first_run.py turns the background compilation on where it tests it)
os.environ["CORTEGE_BACKGROUND_COMPILE"] = "0"

THESIS_K = np.array([[-0.0007, 0, -0.0469, 0], [0, -0.0007, 0, -0.0469]])


@pytest.fixture(scope="session")
def thesis_K():
    return THESIS_K.copy()
