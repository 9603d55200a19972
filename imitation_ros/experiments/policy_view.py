"""The picture of a run that RViz and Foxglove show (through the ``visualizer`` node's
``learner/policy_markers``) and ``imitation-ros bag plot`` draws from a bag: one arrow per open
cell for the greedy action of the learned policy pi_hat at one flag set, coloured by its
confidence (max over the actions of pi_hat), and the mentor's and the observer's trails.

Both take their geometry from :func:`policy_view`, so the markers and the plot hold the same
arrows. Everything is in the ``map`` frame of the topic contract: 1 m cells, origin the map's
lower-left corner, x to the east, y to the north. What is known comes from the topics alone: the
walls from ``map``, the number of states from ``learner/policy``, hence the number of flag sets
(states / open cells), and the locations from ``mentor/state`` and ``observer/experience``.

Nothing here needs ROS; :func:`plot_views` imports matplotlib when it is called.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from imitation_ros import messages
from imitation_ros.domain.gridmap import ACTION_NAMES, ACTION_OFFSETS
from imitation_ros.errors import UserError

#: Half the length of an arrow: it runs through its cell's centre over 0.6 of the cell.
ARROW_HALF_LENGTH = 0.3
#: The confidence colour ramp (viridis at five even stops), from a uniform pi_hat to certainty.
CONFIDENCE_RAMP = ((0.267004, 0.004874, 0.329415), (0.229739, 0.322361, 0.545706),
                   (0.127568, 0.566949, 0.550556), (0.369214, 0.788888, 0.382914),
                   (0.993248, 0.906157, 0.143936))
#: The trails with their colours (RGBA), in drawing order: the mentor's over the observer's.
TRAIL_COLOURS = {"observer": (0.85, 0.1, 0.75, 1.0), "mentor": (1.0, 0.35, 0.0, 1.0)}


class ViewError(UserError, ValueError):
    """Messages that do not make one picture (a policy that does not fit the map, a state or a
    flag set out of range)."""


class Arrow(NamedTuple):
    """The greedy action at one open cell, drawn from ``tail`` to ``head`` (x, y in ``map``)."""

    location: int
    action: int
    confidence: float
    tail: tuple[float, float]
    head: tuple[float, float]
    colour: tuple[float, float, float, float]


@dataclass(frozen=True)
class PolicyView:
    """What is shown at one moment: the walls (bool [rows, cols], row 0 the top), the flag set
    of the arrows, the arrows (by location), and each trail as its continuous pieces (lists of
    cell centres, oldest first)."""

    walls: np.ndarray
    flag_mask: int
    arrows: list[Arrow]
    trails: dict[str, list[list[tuple[float, float]]]]


def confidence_colour(confidence: float, n_actions: int) -> tuple[float, float, float, float]:
    """The RGBA of an arrow whose greedy action has probability ``confidence``: the ramp's start
    at 1 / n_actions (nothing learned), its end at 1."""
    floor = 1.0 / n_actions
    u = min(max((confidence - floor) / (1.0 - floor), 0.0), 1.0) if n_actions > 1 else 1.0
    position = u * (len(CONFIDENCE_RAMP) - 1)
    i = min(int(position), len(CONFIDENCE_RAMP) - 2)
    low, high = np.array(CONFIDENCE_RAMP[i]), np.array(CONFIDENCE_RAMP[i + 1])
    r, g, b = low + (position - i) * (high - low)
    return float(r), float(g), float(b), 1.0


def open_cells(walls: np.ndarray) -> list[tuple[int, int]]:
    """The open cells in row-major order: location ``i`` is the ``i``-th."""
    rows, cols = np.nonzero(~walls)
    return list(zip(rows.tolist(), cols.tolist()))


def flag_sets(walls: np.ndarray, n_states: int) -> int:
    """The number of flag sets, 2**n_flags, of a policy over ``n_states`` states on this map."""
    n_open = int((~walls).sum())
    n_masks = n_states // n_open if n_open else 0
    if n_open == 0 or n_masks * n_open != n_states or n_masks & (n_masks - 1):
        raise ViewError(f"{messages.POLICY} has {n_states} states: not the {n_open} open cells "
                        f"of the {walls.shape[0]} x {walls.shape[1]} map times a power of 2")
    return n_masks


def policy_arrows(walls: np.ndarray, pi_hat: np.ndarray | messages.CompactPolicy,
                  flag_mask: int) -> list[Arrow]:
    """One arrow per open cell (by location) for argmax_a pi_hat(location, flag_mask, a)."""
    policy = messages.CompactPolicy.of(pi_hat)
    n_states, n_actions = policy.shape
    if n_actions != len(ACTION_NAMES):
        raise ViewError(f"{messages.POLICY} has {n_actions} actions; the arrows are "
                        f"{', '.join(ACTION_NAMES)}")
    n_masks = flag_sets(walls, n_states)
    if not 0 <= flag_mask < n_masks:
        raise ViewError(f"flag set {flag_mask} is out of range: the map has "
                        f"{n_masks.bit_length() - 1} flags (0 to {n_masks - 1})")
    rows = policy.rows_at(np.arange(n_states // n_masks) * n_masks + flag_mask)
    arrows = []
    for location, cell in enumerate(open_cells(walls)):
        action = int(np.argmax(rows[location]))
        confidence = float(rows[location, action])
        x, y = messages.cell_centre(cell, walls.shape[0])
        d_row, d_col = ACTION_OFFSETS[action]
        dx, dy = d_col * ARROW_HALF_LENGTH, -d_row * ARROW_HALF_LENGTH   # y grows northwards
        arrows.append(Arrow(location, action, confidence, (x - dx, y - dy), (x + dx, y + dy),
                            confidence_colour(confidence, n_actions)))
    return arrows


def trail(walls: np.ndarray, n_masks: int,
          steps: Sequence[tuple[int, bool]]) -> list[list[tuple[float, float]]]:
    """The cell centres of ``steps`` ((state, episode_start), oldest first) in continuous
    pieces: a piece ends before an episode start and before a step to a cell that is neither
    the same nor a neighbour (the goal's jump back to the start, or steps lost in between)."""
    cells = open_cells(walls)
    n_states = len(cells) * n_masks
    pieces: list[list[tuple[float, float]]] = []
    previous = None
    for state, episode_start in steps:
        if not 0 <= state < n_states:
            raise ViewError(f"state {state} is out of range: the policy has {n_states} states")
        cell = cells[state // n_masks]
        if previous is None or episode_start or \
                abs(cell[0] - previous[0]) + abs(cell[1] - previous[1]) > 1:
            pieces.append([])
        pieces[-1].append(messages.cell_centre(cell, walls.shape[0]))
        previous = cell
    return pieces


def policy_view(walls: np.ndarray, pi_hat: np.ndarray | messages.CompactPolicy,
                trails: dict[str, Sequence[tuple[int, bool]]], flag_mask: int = -1,
                mentor_state: int | None = None) -> PolicyView:
    """The picture of ``pi_hat`` ([S, A] or compact) on ``walls``: the arrows at
    ``flag_mask``, or, when it is -1, at the flags the mentor holds in ``mentor_state`` (none
    before the mentor's first state); ``trails`` maps "mentor" and "observer" to their latest
    (state, episode_start)."""
    policy = messages.CompactPolicy.of(pi_hat)
    n_masks = flag_sets(walls, policy.n_states)
    if mentor_state is not None and not 0 <= mentor_state < policy.n_states:
        raise ViewError(f"state {mentor_state} is out of range: the policy has "
                        f"{policy.n_states} states")
    if flag_mask < 0:
        flag_mask = 0 if mentor_state is None else int(mentor_state) % n_masks
    return PolicyView(walls, flag_mask, policy_arrows(walls, policy, flag_mask),
                      {who: trail(walls, n_masks, trails.get(who, ())) for who in TRAIL_COLOURS})


# -- from a bag ----------------------------------------------------------------------------------
class Snapshot(NamedTuple):
    """The picture at ``time`` seconds after the bag's first message, when the mentor's last
    step was ``step`` (None before its first)."""

    time: float
    step: int | None
    view: PolicyView


def bag_views(reader, times: Sequence[float] | None, trail_length: int, flag_mask: int = -1,
              namespace: str = "") -> tuple[list[Snapshot], collections.Counter]:
    """The pictures the visualizer would have published at ``times`` (seconds from the bag's
    start; None: its end) from a bag's ``map``, ``learner/policy``, ``mentor/state`` and
    ``observer/experience``: at each time the latest map and policy, and the last
    ``trail_length`` states of each stream. Messages that break the topic contract are left
    out, as the visualizer leaves them out; the second value counts them by topic."""
    from imitation_ros.bags.refit import find_topic

    duration = reader.duration / 1e9
    times = sorted([duration] if times is None else times)
    outside = [t for t in times if not 0.0 <= t <= duration]
    if outside:
        raise ViewError(f"time {outside[0]:g} s is outside the bag, which spans 0 to "
                        f"{duration:.3f} s")
    decoders = {messages.MAP: messages.decode_map, messages.POLICY: messages.decode_policy,
                messages.MENTOR_STATE: messages.decode_mentor_state,
                messages.OBSERVER_EXPERIENCE: messages.decode_experience}
    topics = {find_topic(reader, name, namespace): name for name in decoders}
    for name in (messages.MAP, messages.POLICY):
        if name not in topics.values():
            raise ViewError(f"{reader.path}: no {name} topic (it has "
                            f"{', '.join(sorted(reader.topics)) or 'no topics'})")
    topics.pop(None, None)
    cdr = {topic: reader.decoder(topic) for topic in topics}
    latest: dict[str, object] = {}
    recent = {who: collections.deque(maxlen=trail_length) for who in TRAIL_COLOURS}
    rejected: collections.Counter = collections.Counter()
    snapshots: list[Snapshot] = []

    def snapshot(time: float) -> Snapshot:
        missing = [name for name in (messages.MAP, messages.POLICY) if name not in latest]
        if missing:
            raise ViewError(f"no {' and no '.join(missing)} in the bag's first {time:g} s")
        mentor = latest.get(messages.MENTOR_STATE)
        step, state = (None, None) if mentor is None else (mentor.step, mentor.state)
        view = policy_view(latest[messages.MAP], latest[messages.POLICY], recent, flag_mask,
                           state)
        return Snapshot(time, step, view)

    start = reader.start_time or 0
    for message in reader.messages(topics):
        # a picture at t holds every message logged up to t
        while len(snapshots) < len(times) and \
                message.log_time - start > times[len(snapshots)] * 1e9:
            snapshots.append(snapshot(times[len(snapshots)]))
        name = topics[message.topic]
        try:
            value = decoders[name](cdr[message.topic](message.data))
        except messages.ContractError:
            rejected[message.topic] += 1
            continue
        latest[name] = value
        if name == messages.MENTOR_STATE:
            recent["mentor"].append((value.state, value.episode_start))
        elif name == messages.OBSERVER_EXPERIENCE:
            recent["observer"].append((value.state, value.episode_start))
    while len(snapshots) < len(times):
        snapshots.append(snapshot(times[len(snapshots)]))
    return snapshots, rejected


# -- the figure ---------------------------------------------------------------------------------
def figure(snapshots: Sequence[Snapshot], title: str = ""):
    """A matplotlib figure with one panel per snapshot (north up, as RViz shows the ``map``
    frame from above): walls black, open cells grey, the arrows (one quiver per panel, in the
    order of ``view.arrows``) in their confidence colours with the colour bar, the trails with
    a dot where each agent is."""
    import matplotlib

    matplotlib.use("Agg")       # files only
    import matplotlib.pyplot as plt
    from matplotlib.colors import LinearSegmentedColormap, Normalize

    n_actions = len(ACTION_NAMES)
    cmap = LinearSegmentedColormap.from_list("confidence", CONFIDENCE_RAMP)
    rows, cols = snapshots[0].view.walls.shape
    fig, axes = plt.subplots(1, len(snapshots), squeeze=False, constrained_layout=True,
                             figsize=(1.2 + len(snapshots) * max(3.0, 0.55 * cols),
                                      0.9 + max(3.0, 0.55 * rows)))
    for ax, (time, step, view) in zip(axes[0], snapshots):
        rows, cols = view.walls.shape
        ax.imshow(np.where(view.walls, 0.0, 0.82), cmap="gray", vmin=0.0, vmax=1.0,
                  extent=(0, cols, 0, rows), origin="upper", interpolation="nearest")
        tails = np.array([a.tail for a in view.arrows]).reshape(-1, 2)
        heads = np.array([a.head for a in view.arrows]).reshape(-1, 2)
        ax.quiver(tails[:, 0], tails[:, 1], heads[:, 0] - tails[:, 0], heads[:, 1] - tails[:, 1],
                  color=[a.colour for a in view.arrows], angles="xy", scale_units="xy",
                  scale=1.0, width=0.012, headwidth=3.5, headlength=3.5, headaxislength=3.0)
        for who, pieces in view.trails.items():
            colour = TRAIL_COLOURS[who]
            for i, piece in enumerate(pieces):
                xs, ys = zip(*piece)
                ax.plot(xs, ys, color=colour, linewidth=2.0, alpha=0.8,
                        label=who if i == 0 else None)
            if pieces:      # (over every trail)
                ax.plot(*pieces[-1][-1], "o", color=colour, markersize=8,
                        markeredgecolor="black", zorder=4)
        held = [str(i) for i in range(view.flag_mask.bit_length()) if view.flag_mask >> i & 1]
        when = f"t = {time:.2f} s" + ("" if step is None else f", mentor step {step}")
        ax.set_title(f"{when}\nflags held: {', '.join(held) or 'none'}", fontsize=9)
        ax.set(xlim=(0, cols), ylim=(0, rows), aspect="equal", xlabel="x (m, frame map)",
               ylabel="y (m)")
        ax.set_xticks(range(cols + 1))
        ax.set_yticks(range(rows + 1))
        ax.tick_params(labelsize=7)
        if any(view.trails.values()):
            ax.legend(fontsize=7, loc="upper right", framealpha=0.8)
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=Normalize(1.0 / n_actions, 1.0), cmap=cmap),
                       ax=axes[0].tolist(), shrink=0.8)
    bar.set_label(r"confidence $\max_a \hat\pi(s, a)$", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def plot_views(snapshots: Sequence[Snapshot], path: Path, title: str = "") -> Path:
    """The :func:`figure` of ``snapshots`` as a PNG at ``path``."""
    import matplotlib.pyplot as plt

    fig = figure(snapshots, title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
