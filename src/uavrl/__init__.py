"""uavrl: batched UAV flight simulation and deep reinforcement learning.

Importing the package registers its Gymnasium ids::

    import gymnasium as gym
    import uavrl  # noqa: F401  (registers the ids)

    env = gym.make("uavrl/UrbanPursuit-v0")                       # one numpy env
    vec = gym.make_vec("uavrl/UrbanPursuit-v0", num_envs=1024,
                       vectorization_mode="vector_entry_point")   # native batched env
"""

from __future__ import annotations

import gymnasium as gym

__version__ = "0.1.0"

TASKS: dict[str, str] = {
    # CLI name -> Gymnasium id
    "urban-pursuit": "uavrl/UrbanPursuit-v0",
    "attitude-tracking": "uavrl/AttitudeTracking-v0",
    "iot-collection": "uavrl/IoTCollection-v0",
}


def _register() -> None:
    if "uavrl/UrbanPursuit-v0" not in gym.registry:
        gym.register(
            id="uavrl/UrbanPursuit-v0",
            entry_point="uavrl.tasks.urban_pursuit:make_single",
            vector_entry_point="uavrl.tasks.urban_pursuit:make_batched",
        )
    if "uavrl/AttitudeTracking-v0" not in gym.registry:
        gym.register(
            id="uavrl/AttitudeTracking-v0",
            entry_point="uavrl.tasks.attitude_tracking:make_single",
            vector_entry_point="uavrl.tasks.attitude_tracking:make_batched",
        )
    if "uavrl/IoTCollection-v0" not in gym.registry:
        gym.register(
            id="uavrl/IoTCollection-v0",
            entry_point="uavrl.tasks.iot_collection:make_single",
            vector_entry_point="uavrl.tasks.iot_collection:make_batched",
        )


_register()
