"""Seeded randomness of the loop: every random choice of trial ``i`` from ``(seed, purpose, i)``."""

from __future__ import annotations

import hashlib
from typing import Any

import torch

__all__ = ["derived_seed", "generator"]


def derived_seed(seed: int, *parts: Any) -> int:
    """A 63-bit seed from ``seed`` and any parts (SHA-256 of their text): independent streams
    for different purposes and trials, identical on every machine."""
    text = ":".join(str(p) for p in (seed, *parts))
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & ((1 << 63) - 1)


def generator(seed: int, *parts: Any) -> torch.Generator:
    """A ``torch.Generator`` seeded with :func:`derived_seed`."""
    g = torch.Generator()
    g.manual_seed(derived_seed(seed, *parts))
    return g
