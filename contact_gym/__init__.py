"""contact-gym: vision-based extrinsic contact perception and contact-aware robot learning.

Importing the package registers the Gymnasium environments (``ContactPanda-v0`` and the
task environments). Offscreen rendering defaults to EGL (``MUJOCO_GL=egl``); set
``MUJOCO_GL`` yourself before importing mujoco to choose another backend.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from gymnasium.envs.registration import register, registry  # noqa: E402

__version__ = "0.1.0"

_ENVS = {
    "ContactPanda-v0": "contact_gym.envs.contact_panda:ContactPandaEnv",
    "BookInsertion-v0": "contact_gym.envs.book_insertion:BookInsertionEnv",
    "BookInsertionGentle-v0": "contact_gym.envs.book_insertion:make_gentle",
    "BookInsertionNoSlide-v0": "contact_gym.envs.book_insertion:make_no_slide",
    "ToolPush-v0": "contact_gym.envs.tool_push:ToolPushEnv",
    "ToolPoke-v0": "contact_gym.envs.tool_poke:ToolPokeEnv",
}

for _env_id, _entry in _ENVS.items():
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry)

__all__ = ["__version__"]
