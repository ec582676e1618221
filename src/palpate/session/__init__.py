"""Palpation sessions: the ask/tell loop (and, with the robot, its durable store)."""

from palpate.session.session import (
    ImplicitLevel,
    KnownLevel,
    LevelRule,
    Plan,
    Session,
    SessionConfig,
)

__all__ = ["Session", "SessionConfig", "Plan", "LevelRule", "ImplicitLevel", "KnownLevel"]
