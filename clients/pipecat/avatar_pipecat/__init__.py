"""A pipecat video service for the avatar server (``AvatarVideoService``) and an offline
example bot (``avatar_pipecat.bot``). docs/clients.md has the how and the figures."""

from avatar_pipecat.service import AvatarStyleFrame, AvatarVideoService

__all__ = ["AvatarStyleFrame", "AvatarVideoService"]
