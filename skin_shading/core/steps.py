"""Generators of progress steps, the way the core's long computations stay interruptible (numpy only).

A long computation is written as a generator that yields between pieces of work (a bake forwards the
yields as progress and stops between two when cancelled) and returns its result; :func:`run` drives one
to its end for a caller that wants the result at once.
"""

from __future__ import annotations


def run(steps):
    """Drive a generator of steps to its end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def relabelled(steps, message):
    """Re-yield a generator's ``(fraction, message)`` steps with ``message`` instead of its own; its value."""
    while True:
        try:
            fraction, _ = next(steps)
        except StopIteration as done:
            return done.value
        yield fraction, message
