"""The closed loop: the student in the world, with the expert labelling what it sees."""

import gymnasium as _gym

if "tinydrive/Track-v0" not in _gym.registry:
    _gym.register(id="tinydrive/Track-v0", entry_point="tinydrive.loop.env:TrackEnv")
