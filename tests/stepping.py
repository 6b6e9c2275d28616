"""Driving the steps generators the product's long work runs as (``skin_shading.core.steps``)."""

from __future__ import annotations


def drain(steps) -> tuple[list, object]:
    """(every value the generator yielded, in order; the value it returned)."""
    pieces = []
    while True:
        try:
            pieces.append(next(steps))
        except StopIteration as done:
            return pieces, done.value
