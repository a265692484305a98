"""An asymmetric actor-critic policy for SB3's PPO: the critic reads privileged state.

In a task whose hidden state (where the gap is) the agent must find by touch, a value
function that sees only the agent's observations must guess that state, and its guess
blurs the advantages PPO learns from. With :class:`AsymmetricPolicy` the critic's features
extractor also reads the simulator's task state (``obs["privileged"]``, added by
:class:`contact_gym.wrappers.PrivilegedState`) while the actor's never does (Pinto et al.,
"Asymmetric Actor Critic for Image-Based Robot Learning", RSS 2018). Only the critic is
used in training; the policy that acts (``predict``, evaluation, deployment) depends on the
agent's own observations alone, which ``tests/test_asymmetric.py`` checks.

The two extractors are separate networks (``share_features_extractor=False``), so the
actor's is trained by the policy loss alone.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from contact_gym.wrappers import PRIVILEGED_KEY
from policies.extractors import DEFAULT_EXCLUDE, ContactFeaturesExtractor


class AsymmetricPolicy(MultiInputActorCriticPolicy):
    """``MultiInputActorCriticPolicy`` whose critic alone reads ``privileged_keys``.

    Parameters
    ----------
    *args, **kwargs:
        As for :class:`~stable_baselines3.common.policies.MultiInputActorCriticPolicy`.
        The features extractor class (default
        :class:`policies.extractors.ContactFeaturesExtractor`) must take an ``exclude``
        tuple of keys to ignore; ``exclude`` in ``features_extractor_kwargs`` is what both
        extractors ignore besides.
        ``share_features_extractor`` must be left out or False.
    privileged_keys:
        The observation keys only the critic reads; each must be in the observation space.
    """

    def __init__(
        self, *args: Any, privileged_keys: tuple[str, ...] = (PRIVILEGED_KEY,), **kwargs: Any
    ):
        if kwargs.get("share_features_extractor", False):
            raise ValueError(
                "AsymmetricPolicy: the actor and the critic need their own features "
                "extractors (share_features_extractor=False)"
            )
        kwargs["share_features_extractor"] = False
        kwargs.setdefault("features_extractor_class", ContactFeaturesExtractor)
        self.privileged_keys = tuple(privileged_keys)
        if not self.privileged_keys:
            raise ValueError("AsymmetricPolicy: privileged_keys is empty")
        observation_space = kwargs.get("observation_space", args[0] if args else None)
        missing = [k for k in self.privileged_keys if k not in observation_space.spaces]
        if missing:
            raise ValueError(
                f"AsymmetricPolicy: privileged keys {missing} are not in the observation "
                f"(keys: {sorted(observation_space.spaces)}; add them with PrivilegedState)"
            )
        super().__init__(*args, **kwargs)

    def make_features_extractor(self) -> BaseFeaturesExtractor:
        kwargs = dict(self.features_extractor_kwargs)
        shared_exclude = tuple(kwargs.pop("exclude", DEFAULT_EXCLUDE))
        shared_exclude = tuple(k for k in shared_exclude if k not in self.privileged_keys)
        # SB3 builds the actor's extractor first (``self.features_extractor``), then the
        # critic's: the first one built must not see the privileged keys.
        building_critic = "features_extractor" in self._modules
        exclude = shared_exclude if building_critic else shared_exclude + self.privileged_keys
        return self.features_extractor_class(self.observation_space, exclude=exclude, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["privileged_keys"] = self.privileged_keys
        return data
