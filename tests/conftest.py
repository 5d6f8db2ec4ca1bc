import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

THESIS_K = np.array([[-0.0007, 0, -0.0469, 0], [0, -0.0007, 0, -0.0469]])


@pytest.fixture(scope="session")
def thesis_K():
    return THESIS_K.copy()
