"""Gymnasium environments of contact-gym."""

from contact_gym.envs.book_insertion import BookInsertionConfig, BookInsertionEnv
from contact_gym.envs.contact_panda import ContactPandaEnv, EnvConfig
from contact_gym.envs.tool_poke import ToolPokeConfig, ToolPokeEnv
from contact_gym.envs.tool_push import ToolPushConfig, ToolPushEnv

__all__ = [
    "BookInsertionConfig",
    "BookInsertionEnv",
    "ContactPandaEnv",
    "EnvConfig",
    "ToolPokeConfig",
    "ToolPokeEnv",
    "ToolPushConfig",
    "ToolPushEnv",
]
