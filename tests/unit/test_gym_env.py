"""FlagWorld as a Gymnasium environment: the checker, the spaces, seeding, and agreement with
GridEnvironment (the simulator every experiment uses)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

from imitation_ros.domain.environment import GridEnvironment
from imitation_ros.domain.gridmap import MapError, builtin_map_path
from imitation_ros.domain.gym_env import ENV_ID, FlagWorldEnv

SMALL_MAP = "S.F\n.#G\n"


def test_passes_gymnasium_env_checker():
    check_env(gym.make(ENV_ID).unwrapped, skip_render_check=True)
    check_env(gym.make(ENV_ID, map_text=SMALL_MAP, episodic=True, render_mode="ansi").unwrapped)


def test_registered_with_discrete_spaces_and_time_limit():
    env = gym.make(ENV_ID)
    assert env.observation_space == gym.spaces.Discrete(264)
    assert env.action_space == gym.spaces.Discrete(4)
    observation, info = env.reset(seed=3)
    assert observation == env.unwrapped.mdp.start_state and info["flags"] == 0
    for _ in range(env.spec.max_episode_steps - 1):
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not (terminated or truncated)
    assert env.step(0)[3] is True                     # truncated at max_episode_steps


def test_map_file_through_make(tmp_path):
    path = tmp_path / "tiny.map"
    path.write_text(SMALL_MAP)
    env = gym.make(ENV_ID, map_file=str(path), slip=0.0)
    assert env.observation_space.n == 5 * 2
    assert gym.make(ENV_ID, map_file=builtin_map_path()).observation_space.n == 264
    with pytest.raises(MapError):
        gym.make(ENV_ID, map_file=str(tmp_path / "missing.map"))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), actions=st.lists(st.integers(0, 3), min_size=1,
                                                             max_size=300))
def test_same_transitions_as_grid_environment(seed, actions):
    env = FlagWorldEnv()
    observation, _ = env.reset(seed=seed)
    world = GridEnvironment(env.mdp, np.random.default_rng(seed))
    assert observation == world.state
    for action in actions:
        state, reward, *_ = env.step(action)
        assert (state, reward) == world.step(action)


def test_seeding_conventions():
    env = FlagWorldEnv()
    def rollout(seed):
        env.reset(seed=seed)
        return [env.step(a % 4)[0] for a in range(200)]
    assert rollout(7) == rollout(7)
    assert rollout(7) != rollout(8)
    # reset without a seed keeps the generator going (it does not reseed)
    env.reset(seed=7)
    first = [env.step(1)[0] for _ in range(50)]
    env.reset()
    assert [env.step(1)[0] for _ in range(50)] != first


def test_episodic_mode_terminates_on_the_paying_step():
    env = FlagWorldEnv(map_text="SG\n", slip=0.0, episodic=True)
    env.reset(seed=0)
    state, reward, terminated, _, _ = env.step(1)      # E: enter the goal
    assert env.mdp.is_goal(state) and reward == 0 and not terminated
    state, reward, terminated, _, _ = env.step(0)      # leave it: back to the start
    assert state == env.mdp.start_state and terminated


def test_render_and_bad_actions():
    env = FlagWorldEnv(map_text=SMALL_MAP, render_mode="ansi")
    env.reset(seed=0)
    assert env.render().splitlines()[0] == "A.F"
    with pytest.raises(ValueError):
        env.step(4)
    with pytest.raises(RuntimeError):
        FlagWorldEnv().step(0)


@pytest.mark.parametrize("code", [
    "import gymnasium as gym, imitation_ros\ngym.register_envs(imitation_ros)\n"
    "env = gym.make('imitation_ros/FlagWorld-v0')",
    "import gymnasium as gym\n"
    "env = gym.make('imitation_ros.domain.gym_env:imitation_ros/FlagWorld-v0')",
    "import gymnasium as gym, imitation_ros\n"
    "from imitation_ros.domain.gridmap import builtin_map_path\n"
    "env = gym.make('imitation_ros/FlagWorld-v0', map_file=builtin_map_path())",
])
def test_registered_as_gymnasium_packages_register(code):
    """In a fresh interpreter: importing the package registers the environment (Gymnasium 1.x
    style), and the ``module:id`` form imports it on demand."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-c", f"{code}\nassert env.observation_space.n == 264"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
