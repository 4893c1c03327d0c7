"""Collision checking of the dual-arm cell (numpy broad phase, coal narrow phase)."""

from twinfit_core.collision.world import CellCollisionWorld, CollisionResult

__all__ = ["CellCollisionWorld", "CollisionResult"]
