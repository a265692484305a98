"""Gymnasium environments of contact-gym."""

from contact_gym.envs.contact_panda import ContactPandaEnv, EnvConfig

__all__ = ["ContactPandaEnv", "EnvConfig"]
