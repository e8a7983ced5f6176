"""Experiments of the paper (Section IV, SPEC §6): targets, tracking, gating, obstacle, metrics, stats."""
