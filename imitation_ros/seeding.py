"""One seeded random stream per component, so a run is reproducible whether its parts share a
process (the batch experiments) or not (the ROS nodes)."""

from __future__ import annotations

import numpy as np

#: The components that draw random numbers; the value is part of each stream's spawn key.
COMPONENTS = {"mentor": 0, "observer": 1, "learner": 2, "baseline": 3, "sensor": 4,
              "tuning": 5}


def component_rng(seed: int, component: str, run: int = 0) -> np.random.Generator:
    """The random stream of ``component`` in run ``run`` of an experiment seeded with ``seed``."""
    if component not in COMPONENTS:
        raise ValueError(f"unknown component {component!r}; expected one of {sorted(COMPONENTS)}")
    if seed < 0 or run < 0:
        raise ValueError("seed and run must be >= 0")
    sequence = np.random.SeedSequence(entropy=int(seed),
                                      spawn_key=(int(run), COMPONENTS[component]))
    return np.random.default_rng(sequence)
