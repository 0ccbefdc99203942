"""The gymnasium id `peginsert/Insertion-v0`; registering it imports gymnasium only, not the simulator."""

from __future__ import annotations

import gymnasium

ENV_ID = "peginsert/Insertion-v0"


def register_envs() -> None:
    """Register the id (idempotent). `import peginsert.envs` calls it, so `gymnasium.make(ENV_ID)` works
    after that import, as for any gymnasium env package."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="peginsert.envs.gym_env:InsertionGymEnv", max_episode_steps=None)
