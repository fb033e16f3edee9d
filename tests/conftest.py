import numpy as np
import pytest

from estimator.kinematics import Kinematics
from estimator.params import PAPER


@pytest.fixture(scope="session")
def kin() -> Kinematics:
    return Kinematics(PAPER)


def random_reachable_poses(kin: Kinematics, n: int, seed: int = 0, margin: float = 0.1) -> np.ndarray:
    """n random positions in a box around home that are reachable and away from singularities."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x = rng.uniform([-0.06, -0.06, 0.075], [0.06, 0.06, 0.17])
        try:
            if kin.singularity_measure(x) > margin:
                out.append(x)
        except ValueError:
            continue
    return np.array(out)
