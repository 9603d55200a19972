"""imitation_ros: imitation learning with graphical models (Verma & Rao, ECML 2007) for ROS 2.

The layers, each importing only those before it (docs/architecture.md):
:mod:`~imitation_ros.settings` and :mod:`~imitation_ros.messages` (every setting; the topic
contract without ROS), :mod:`~imitation_ros.domain`, :mod:`~imitation_ros.control`,
:mod:`~imitation_ros.learning`, :mod:`~imitation_ros.config`, then
:mod:`~imitation_ros.baselines`, :mod:`~imitation_ros.bags` and
:mod:`~imitation_ros.experiments`; on top the thin ROS 2 nodes of :mod:`~imitation_ros.ros`
and the command line, :mod:`~imitation_ros.cli`.
"""

__version__ = "0.1.0"

#: The Gymnasium environment id of FlagWorld (:class:`imitation_ros.domain.gym_env.FlagWorldEnv`).
ENV_ID = "imitation_ros/FlagWorld-v0"
#: Steps before truncation when made through ``gymnasium.make`` (overridable there).
MAX_EPISODE_STEPS = 1000


def _register_environment() -> None:
    """Register :data:`ENV_ID` with Gymnasium, as Gymnasium 1.x packages do on import
    (``import imitation_ros; gymnasium.register_envs(imitation_ros)``). The entry point is a
    string, so the environment module (and the rest of the package) is imported only by
    ``gymnasium.make``; without Gymnasium installed there is nothing to register."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:
        return
    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point="imitation_ros.domain.gym_env:FlagWorldEnv",
                 max_episode_steps=MAX_EPISODE_STEPS)


_register_environment()
