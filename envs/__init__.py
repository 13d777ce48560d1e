"""Gymnasium environments of tmskills (installed as ``tmskills.envs``)."""

from tmskills.envs.wiping import InjectionOnly, WipingEnv

__all__ = ["InjectionOnly", "WipingEnv"]
