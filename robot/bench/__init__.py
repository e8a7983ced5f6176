"""Benches: the twin (SimBench) and the real robot (SerialBench) behind one interface."""

from robot.bench.base import Bench, Event, Frame

__all__ = ["Bench", "Event", "Frame"]
