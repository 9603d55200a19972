"""How the observer sees the mentor: observation models P(O_t | S^m_t) (issue 10).

Each model is one class with two sides, so the simulated sensor and the learner share its math:

- :meth:`~Sensor.sample` ``(state, rng)`` draws what the sensor reports of the mentor's true
  state, from the caller's own seeded stream (``component_rng(seed, "sensor", run)``);
- :meth:`~Sensor.likelihood` ``(observation)`` gives P(observation | s) as a sparse vector over
  states (:class:`Likelihood`: the states it allows and their weights; every other state has 0).

A missing frame is ``None``: every model gives it a flat likelihood over all states (a step of
the chain the sensor says nothing about, never a cut).

The observations are plain values:

====================  ============================  ============================================
model                 observation                   flags
====================  ============================  ============================================
:class:`ExactSensor`  the state (``int``)           observed
:class:`CellNoise`    a state (``int``)             observed; the cell is noisy
:class:`LocationOnly` a location (``int``)          hidden; the cell may be noisy too (``rho``)
:class:`PoseSensor`   :class:`Pose` ``(x, y)``      hidden; Gaussian noise in the ``map`` frame
:class:`Dropout`      the wrapped model's, or None  as the wrapped model
====================  ============================  ============================================

Positions follow :func:`imitation_ros.messages.cell_centre`: 1 m cells, the origin at the
lower-left corner of the map, row 0 at the top.

How the ROS ``mentor_tracker`` node uses this: build the model once from the map
(:func:`make_sensor`), then for each true mentor state call ``sensor.sample(state, rng)`` with
the node's own stream and publish the result (a :class:`Pose` directly as the pose of a
PoseWithCovarianceStamped, with ``sensor.covariance`` as its x/y block; a cell or state as the
centre of its cell, :meth:`Sensor.position`); ``None`` means publish nothing this step. The
learner turns each received message back into an observation (:meth:`PoseSensor.observe` for a
pose, which also takes a tracker's own covariance) and hands the sequence to the aware EM
(:mod:`imitation_ros.learning.observed`), which calls :meth:`~Sensor.likelihood`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from imitation_ros.domain.gridmap import ACTION_OFFSETS, GridMap, OnGrid
from imitation_ros.messages import CELL_VARIANCE, ObservationFrame, cell_centre
from imitation_ros.settings import OBSERVATION_MODELS

#: The observation models by name (the experiment's and the settings' choices).
OBSERVATIONS = OBSERVATION_MODELS


class Likelihood(NamedTuple):
    """P(observation | s) over the states ``states`` (sorted, distinct); 0 elsewhere."""

    states: np.ndarray     # int64
    weights: np.ndarray    # float64, > 0


class Pose(NamedTuple):
    """A position (x, y) in the ``map`` frame, with the reporting tracker's 2 x 2 covariance
    (None: the sensor's own)."""

    x: float
    y: float
    covariance: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class Sensor(OnGrid):
    """The map's geometry the models share; a subclass defines the noise. ``n_masks`` flag sets
    per location (states are ``location * n_masks + mask``, as in :mod:`.mdp`)."""

    grid: GridMap
    locations: np.ndarray = field(init=False, repr=False)       # [L, 2] (row, col)
    centres: np.ndarray = field(init=False, repr=False)         # [L, 2] (x, y)
    neighbours: tuple = field(init=False, repr=False)           # per location: open 4-neighbours

    def __post_init__(self):
        grid = self.grid
        cells = np.array(grid.cells, dtype=np.int64).reshape(-1, 2)
        index = grid.location_index()
        rows, cols = grid.shape
        neighbours = []
        for r, c in cells.tolist():
            around = [index[r + dr, c + dc] for dr, dc in ACTION_OFFSETS
                      if 0 <= r + dr < rows and 0 <= c + dc < cols and index[r + dr, c + dc] >= 0]
            neighbours.append(np.array(around, dtype=np.int64))
        centres = np.array([cell_centre(cell, rows) for cell in grid.cells]).reshape(-1, 2)
        object.__setattr__(self, "locations", cells)
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "neighbours", tuple(neighbours))

    # -- the state encoding (sizes: OnGrid) -----------------------------------------------------
    def position(self, state: int) -> tuple[float, float]:
        """The centre (x, y) of the state's cell in the ``map`` frame."""
        x, y = self.centres[int(state) // self.n_masks]
        return float(x), float(y)

    def flat(self) -> Likelihood:
        """The likelihood of a missing frame: 1 for every state."""
        return Likelihood(np.arange(self.n_states, dtype=np.int64), np.ones(self.n_states))

    # -- the two sides -------------------------------------------------------------------------
    def sample(self, state: int, rng: np.random.Generator):
        """What the sensor reports when the mentor is in ``state``."""
        raise NotImplementedError

    def likelihood(self, observation) -> Likelihood:
        """P(observation | s) for every state s it allows; flat for ``None``."""
        raise NotImplementedError

    def naive_state(self, observation) -> int | None:
        """The state a learner that takes the observation at face value believes (flags not
        observed: none held); None for a missing frame."""
        raise NotImplementedError

    # -- an optional noise parameter, learned by EM ---------------------------------------------
    #: The name of the one scalar noise parameter (None: the model has none).
    noise_name: ClassVar[str | None] = None

    @property
    def noise(self) -> float:
        return 0.0

    def with_noise(self, value: float) -> "Sensor":
        """The same model with another noise value."""
        raise ValueError(f"{type(self).__name__} has no noise parameter")

    def fit_noise(self, observations, supports: list[Likelihood],
                  posteriors: list[np.ndarray]) -> float:
        """The noise value that maximises the expected log-likelihood of ``observations`` under
        the state posteriors (``posteriors[t]`` over ``supports[t].states``): the M-step of the
        noise parameter."""
        raise ValueError(f"{type(self).__name__} has no noise parameter")

    def node_likelihood(self, observations, supports: list[Likelihood]) -> np.ndarray:
        """P(o_t | s) under this model for the states of each ``supports[t]`` (the supports of
        another noise value: a state this model does not allow gets 0), frame after frame: how
        the EM re-weights its fixed lattice after a noise M-step."""
        like = []
        for observation, support in zip(observations, supports):
            new = self.likelihood(observation)
            found = np.clip(np.searchsorted(new.states, support.states), 0,
                            max(len(new.states) - 1, 0))
            hit = new.states[found] == support.states
            like.append(np.where(hit, new.weights[found], 0.0))
        return np.concatenate(like) if like else np.zeros(0)


@dataclass(frozen=True, eq=False)
class CellNoise(Sensor):
    """The observed cell is the true one with probability ``1 - rho``, else one of its open
    4-neighbours, uniformly (a cell without open neighbours is always reported right). With
    ``flags`` the observation is the state (the flags as they are), else the location only."""

    rho: float = 0.0
    flags: bool = True
    noise_name = "rho"

    def __post_init__(self):
        super().__post_init__()
        if not 0.0 <= self.rho <= 1.0:
            raise ValueError(f"rho must be in [0, 1], got {self.rho}")
        # inverse neighbourhoods: for each observed location, the true locations that can
        # report it, with P(observed | true) split into the kept and the moved part
        sources: list[list[tuple[int, bool]]] = [[(loc, True)] for loc in
                                                  range(self.n_locations)]
        for true, around in enumerate(self.neighbours):
            for seen in around.tolist():
                sources[seen].append((true, False))
        tables = []
        for seen, pairs in enumerate(sources):
            pairs.sort()
            true = np.array([p[0] for p in pairs], dtype=np.int64)
            same = np.array([p[1] for p in pairs], dtype=bool)
            moved_share = np.array([1.0 / max(len(self.neighbours[t]), 1) for t in true])
            alone = np.array([len(self.neighbours[t]) == 0 for t in true])
            tables.append((true, same, moved_share, alone))
        object.__setattr__(self, "_sources", tuple(tables))

    @property
    def noise(self) -> float:
        return self.rho

    def with_noise(self, value: float) -> "CellNoise":
        return type(self)(self.grid, rho=float(value), flags=self.flags)

    def _split(self, observation) -> tuple[int, int | None]:
        """(observed location, observed mask or None)."""
        code = int(observation)
        if self.flags:
            if not 0 <= code < self.n_states:
                raise ValueError(f"observed state {code} out of range [0, {self.n_states})")
            return code // self.n_masks, code % self.n_masks
        if not 0 <= code < self.n_locations:
            raise ValueError(f"observed location {code} out of range [0, {self.n_locations})")
        return code, None

    def sample(self, state: int, rng: np.random.Generator) -> int:
        location, mask = divmod(int(state), self.n_masks)
        around = self.neighbours[location]
        if len(around) and rng.random() < self.rho:
            location = int(around[rng.integers(len(around))])
        return location * self.n_masks + mask if self.flags else location

    def likelihood(self, observation) -> Likelihood:
        if observation is None:
            return self.flat()
        seen, mask = self._split(observation)
        true, same, moved_share, alone = self._sources[seen]
        weights = np.where(same, np.where(alone, 1.0, 1.0 - self.rho), self.rho * moved_share)
        keep = weights > 0
        true, weights = true[keep], weights[keep]
        if mask is not None:
            return Likelihood(true * self.n_masks + mask, weights)
        masks = np.arange(self.n_masks)
        return Likelihood((true[:, None] * self.n_masks + masks).ravel(),
                          np.repeat(weights, self.n_masks))

    def naive_state(self, observation) -> int | None:
        if observation is None:
            return None
        seen, mask = self._split(observation)
        return seen * self.n_masks + (mask or 0)

    def fit_noise(self, observations, supports, posteriors) -> float:
        # log P = n_kept log(1 - rho) + n_moved log rho + const: rho = E[n_moved] / E[n]
        # over the frames of cells that have neighbours (the others say nothing of rho)
        moved = total = 0.0
        for observation, support, posterior in zip(observations, supports, posteriors):
            if observation is None:
                continue
            seen, _ = self._split(observation)
            true = support.states // self.n_masks
            can_move = np.array([len(self.neighbours[t]) > 0 for t in true])
            moved += float(posterior[(true != seen) & can_move].sum())
            total += float(posterior[can_move].sum())
        return moved / total if total > 0 else self.rho


@dataclass(frozen=True, eq=False)
class ExactSensor(CellNoise):
    """O = S: the mentor's state, flags included (today's case)."""

    noise_name = None

    def __post_init__(self):
        if self.rho != 0.0 or not self.flags:
            raise ValueError("the exact sensor has no noise and observes the flags")
        super().__post_init__()

    def sample(self, state: int, rng: np.random.Generator) -> int:
        return int(state)

    def likelihood(self, observation) -> Likelihood:
        if observation is None:
            return self.flat()
        self._split(observation)
        return Likelihood(np.array([int(observation)], dtype=np.int64), np.ones(1))

    def with_noise(self, value: float) -> Sensor:
        return Sensor.with_noise(self, value)

    def fit_noise(self, observations, supports, posteriors) -> float:
        return Sensor.fit_noise(self, observations, supports, posteriors)


@dataclass(frozen=True, eq=False)
class LocationOnly(CellNoise):
    """The location (cell) only, the flags hidden; the cell noisy with ``rho`` as in
    :class:`CellNoise`."""

    flags: bool = False

    def __post_init__(self):
        if self.flags:
            raise ValueError("a location-only sensor does not observe the flags")
        super().__post_init__()


@dataclass(frozen=True, eq=False)
class PoseSensor(Sensor):
    """A position (x, y) in the ``map`` frame: the centre of the true cell plus Gaussian noise
    of covariance ``sigma**2 I`` (in cells = metres); the flags hidden.

    The likelihood of a state is that of its cell under the Gaussian around the observation
    (symmetric in the two): the density at the cell's centre (``method="centre"``) or the
    probability of the 1 x 1 cell's square (``"integral"``, which needs a diagonal covariance).
    Cells whose centre lies more than ``truncate`` standard deviations (Mahalanobis) away are left
    out, but the nearest open cell is always kept, so a far-off report still says something.
    Walls are not states and get nothing.
    """

    sigma: float = 0.5
    method: str = "centre"
    truncate: float = 3.0
    noise_name = "sigma"

    def __post_init__(self):
        super().__post_init__()
        if not self.sigma > 0 or not math.isfinite(self.sigma):
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if self.method not in ("centre", "integral"):
            raise ValueError(f"method must be 'centre' or 'integral', got {self.method!r}")
        if not self.truncate > 0:
            raise ValueError(f"truncate must be > 0, got {self.truncate}")

    @property
    def noise(self) -> float:
        return self.sigma

    def with_noise(self, value: float) -> "PoseSensor":
        return type(self)(self.grid, sigma=float(value), method=self.method,
                          truncate=self.truncate)

    @property
    def covariance(self) -> np.ndarray:
        return self.sigma ** 2 * np.eye(2)

    def observe(self, x: float, y: float, covariance=None) -> Pose:
        """The observation of a reported position (a tracker's 2 x 2 x/y covariance, or None for
        the sensor's own); a ValueError for a non-finite position or a covariance that is not
        symmetric positive definite."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("the position must be finite")
        if covariance is not None:
            covariance = np.array(covariance, dtype=np.float64).reshape(2, 2)
            if not np.all(np.isfinite(covariance)) or \
                    not np.allclose(covariance, covariance.T) or \
                    np.linalg.eigvalsh(covariance)[0] <= 0:
                raise ValueError("the covariance must be symmetric positive definite")
        return Pose(float(x), float(y), covariance)

    def sample(self, state: int, rng: np.random.Generator) -> Pose:
        x, y = self.position(state)
        dx, dy = rng.normal(0.0, self.sigma, size=2)
        return Pose(x + float(dx), y + float(dy))

    def _location_weights(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        covariance = self.covariance if pose.covariance is None else pose.covariance
        offset = self.centres - np.array([pose.x, pose.y])
        precision = np.linalg.inv(covariance)
        distance2 = np.einsum("li,ij,lj->l", offset, precision, offset)
        keep = distance2 <= self.truncate ** 2
        keep[int(np.argmin(distance2))] = True
        locations = np.flatnonzero(keep)
        if self.method == "centre":
            norm = 1.0 / (2 * math.pi * math.sqrt(np.linalg.det(covariance)))
            # relative to the nearest kept cell, so a far-off report does not underflow to 0;
            # the lost constant is the same for every state
            d2 = distance2[locations]
            weights = norm * np.exp(-0.5 * (d2 - d2.min())) * math.exp(-0.5 * d2.min())
            if not np.any(weights > 0):
                weights = np.exp(-0.5 * (d2 - d2.min()))
        else:
            if abs(covariance[0, 1]) > 0 or abs(covariance[1, 0]) > 0:
                raise ValueError("the integral likelihood needs a diagonal covariance")
            sx, sy = math.sqrt(covariance[0, 0]), math.sqrt(covariance[1, 1])
            cx, cy = self.centres[locations].T
            weights = self._cell_mass(cx - pose.x, sx) * self._cell_mass(cy - pose.y, sy)
            if not np.any(weights > 0):
                weights = np.exp(-0.5 * (distance2[locations] - distance2[locations].min()))
        positive = weights > 0
        return locations[positive], weights[positive]

    def likelihood(self, observation) -> Likelihood:
        if observation is None:
            return self.flat()
        locations, weights = self._location_weights(observation)
        masks = np.arange(self.n_masks)
        return Likelihood((locations[:, None] * self.n_masks + masks).ravel(),
                          np.repeat(weights, self.n_masks))

    def _offsets(self, observations, supports) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per node of the supports: the offset (dx, dy) of its cell's centre from the frame's
        pose, and whether its frame depends on sigma (a pose without its own covariance)."""
        sizes = np.array([len(s.states) for s in supports], dtype=np.int64)
        own = np.array([o is not None and o.covariance is None for o in observations], bool)
        xy = np.array([(o.x, o.y) if o is not None else (0.0, 0.0) for o in observations],
                      dtype=np.float64).reshape(-1, 2)
        states = np.concatenate([s.states for s in supports]) if supports else \
            np.zeros(0, np.int64)
        offset = self.centres[states // self.n_masks] - np.repeat(xy, sizes, axis=0)
        return offset[:, 0], offset[:, 1], np.repeat(own, sizes)

    def node_likelihood(self, observations, supports) -> np.ndarray:
        # vectorised on the fixed supports: only the frames with the sensor's own sigma change
        like = np.concatenate([s.weights for s in supports]) if supports else np.zeros(0)
        dx, dy, own = self._offsets(observations, supports)
        if not own.any():
            return like
        if self.method == "centre":
            d2 = (dx[own] ** 2 + dy[own] ** 2) / self.sigma ** 2
            # relative to each frame's nearest node where the density underflows (as likelihood)
            sizes = np.array([len(s.states) for s in supports], dtype=np.int64)
            frame = np.repeat(np.arange(len(supports)), sizes)[own]
            nearest = np.full(len(supports), np.inf)
            np.minimum.at(nearest, frame, d2)
            under = (np.exp(-0.5 * nearest) == 0)[frame]
            norm = np.where(under, 1.0, 1.0 / (2 * math.pi * self.sigma ** 2))
            like[own] = norm * np.exp(-0.5 * (d2 - np.where(under, nearest[frame], 0.0)))
        else:
            like[own] = self._cell_mass(dx[own], self.sigma) * self._cell_mass(dy[own],
                                                                              self.sigma)
        return like

    @staticmethod
    def _cell_mass(offset: np.ndarray, sigma: float) -> np.ndarray:
        """P(a cell's interval [offset - 0.5, offset + 0.5] around the report | N(0, sigma^2))."""
        from scipy import special  # (here: scipy.special costs every node ~0.05 s to import)
        root = sigma * math.sqrt(2)
        return 0.5 * (special.erf((offset + 0.5) / root) - special.erf((offset - 0.5) / root))

    def fit_noise(self, observations, supports, posteriors) -> float:
        """sigma's M-step. ``"centre"``: log P(o | s) = -log(2 pi sigma^2) - |o - c(s)|^2 /
        (2 sigma^2), so sigma^2 = E[|o - c(s)|^2] / 2 over the frames with the sensor's own
        covariance; ``"integral"``: the expected log cell mass maximised numerically."""
        dx, dy, own = self._offsets(observations, supports)
        weight = np.concatenate(posteriors)[own] if posteriors else np.zeros(0)
        dx, dy = dx[own], dy[own]
        total = float(weight.sum())
        if total <= 0:
            return self.sigma
        if self.method == "centre":
            return math.sqrt(float(np.sum(weight * (dx ** 2 + dy ** 2))) / (2 * total))

        def minus_expected_log_mass(log_sigma):
            sigma = math.exp(log_sigma)
            with np.errstate(divide="ignore"):
                mass = self._cell_mass(dx, sigma) * self._cell_mass(dy, sigma)
                return -float(np.sum(weight * np.log(np.maximum(mass, 1e-300))))

        from scipy import optimize  # (as special above)
        found = optimize.minimize_scalar(minus_expected_log_mass, method="bounded",
                                         bounds=(math.log(1e-3), math.log(100.0)),
                                         options={"xatol": 1e-8})
        return float(math.exp(found.x))

    def naive_state(self, observation) -> int | None:
        """The state of the cell the pose falls in (the nearest open cell if in a wall or off
        the map), no flags."""
        if observation is None:
            return None
        offset = self.centres - np.array([observation.x, observation.y])
        inside = np.all(np.abs(offset) <= 0.5, axis=1)
        location = int(np.argmax(inside)) if inside.any() else \
            int(np.argmin((offset ** 2).sum(axis=1)))
        return location * self.n_masks


@dataclass(frozen=True, eq=False)
class Dropout(Sensor):
    """Another model whose frames go missing with probability ``delta`` each, independently of
    the state (so a missing frame carries no information: a flat likelihood)."""

    inner: Sensor | None = None
    delta: float = 0.0

    def __post_init__(self):
        if self.inner is None:
            raise ValueError("Dropout wraps another sensor")
        if not 0.0 <= self.delta <= 1.0:
            raise ValueError(f"delta must be in [0, 1], got {self.delta}")
        super().__post_init__()

    @property
    def noise_name(self) -> str | None:
        return self.inner.noise_name

    @property
    def noise(self) -> float:
        return self.inner.noise

    def with_noise(self, value: float) -> "Dropout":
        return Dropout(self.grid, inner=self.inner.with_noise(value), delta=self.delta)

    def sample(self, state: int, rng: np.random.Generator):
        # (the same two draws whatever delta is: one stream gives comparable runs)
        missing = rng.random() < self.delta
        observation = self.inner.sample(state, rng)
        return None if missing else observation

    def likelihood(self, observation) -> Likelihood:
        return self.inner.likelihood(observation)

    def naive_state(self, observation) -> int | None:
        return self.inner.naive_state(observation)

    def fit_noise(self, observations, supports, posteriors) -> float:
        return self.inner.fit_noise(observations, supports, posteriors)

    def node_likelihood(self, observations, supports) -> np.ndarray:
        return self.inner.node_likelihood(observations, supports)


def make_sensor(grid: GridMap, observation: str = "exact", noise: float = 0.0,
                dropout: float = 0.0, **options) -> Sensor:
    """The model by name (:data:`OBSERVATIONS`): ``noise`` is rho for ``cell`` and ``location``,
    sigma (in cells) for ``pose``; ``dropout`` wraps it in :class:`Dropout` when > 0."""
    if observation == "exact":
        if noise:
            raise ValueError("the exact sensor has no noise")
        sensor: Sensor = ExactSensor(grid)
    elif observation == "cell":
        sensor = CellNoise(grid, rho=noise, **options)
    elif observation == "location":
        sensor = LocationOnly(grid, rho=noise, **options)
    elif observation == "pose":
        sensor = PoseSensor(grid, sigma=noise, **options)
    else:
        raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, "
                         f"got {observation!r}")
    return Dropout(grid, inner=sensor, delta=dropout) if dropout else sensor


# -- frames: an observation on mentor/observation (the contract: imitation_ros.messages) ---------
def _core(sensor: Sensor) -> Sensor:
    """The model that gives the observations' form (the one a Dropout wraps)."""
    return sensor.inner if isinstance(sensor, Dropout) else sensor


def observation_frame(sensor: Sensor, step: int, observation) -> ObservationFrame:
    """The mentor/observation frame of ``observation`` (what ``sensor.sample`` gave at
    ``step``; None: not detected)."""
    if observation is None:
        return ObservationFrame(int(step), None)
    core = _core(sensor)
    if isinstance(core, PoseSensor):
        covariance = core.covariance if observation.covariance is None else \
            observation.covariance
        return ObservationFrame(int(step), (observation.x, observation.y),
                                tuple(float(v) for v in np.ravel(covariance)))
    code = int(observation)
    flags = isinstance(core, CellNoise) and core.flags
    location, mask = divmod(code, core.n_masks) if flags else (code, 0)
    x, y = (float(v) for v in core.centres[location])
    return ObservationFrame(int(step), (x, y), (CELL_VARIANCE, 0.0, 0.0, CELL_VARIANCE),
                            float(mask))


def frame_observation(sensor: Sensor, frame: ObservationFrame):
    """What ``sensor``'s learner makes of a frame from any tracker: None (not detected), a
    :class:`Pose` with the frame's covariance (pose), or the code of the open cell the position
    falls in, with the flag set of ``z`` for a sensor that sees flags; a ValueError saying why
    a frame does not fit (a wall or off the map, flags that are not a set of this map's)."""
    if frame.position is None:
        return None
    core = _core(sensor)
    x, y = frame.position
    if isinstance(core, PoseSensor):
        return core.observe(x, y, np.reshape(frame.covariance, (2, 2)))
    rows, cols = core.grid.shape
    row, col = rows - 1 - math.floor(y), math.floor(x)
    location = core.grid.location_index()[row, col] if 0 <= row < rows and 0 <= col < cols \
        else -1
    if location < 0:
        raise ValueError(f"({x:g}, {y:g}) is not in an open cell of the map")
    if not (isinstance(core, CellNoise) and core.flags):
        return int(location)
    mask = frame.z
    if not (mask == int(mask) and 0 <= mask < core.n_masks):
        raise ValueError(f"flag set {mask!r} (position.z) is not one of this map's "
                         f"(0..{core.n_masks - 1})")
    return int(location) * core.n_masks + int(mask)
