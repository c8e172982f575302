"""Animation inference on ONNX (no torch): visemes + z_style -> per-frame face parameters,
whole or in chunks that equal the whole (``chunks.py`` for the receptive-field arithmetic)."""

from avatar_runtime.animation.animator import Animator
from avatar_runtime.animation.chunks import ChunkPlan, ReceptiveFields, chunk_ranges, plan_chunk

__all__ = ["Animator", "ChunkPlan", "ReceptiveFields", "chunk_ranges", "plan_chunk"]
