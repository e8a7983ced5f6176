"""Benches: the twin (SimBench) and the real robot (SerialBench) behind one interface."""

from robot.bench.base import Bench

__all__ = ["Bench"]
