"""Sample stamps: sample k of period T is stamped k * T_ns exactly, in integer nanoseconds
(docs/ros_interface.md), so every node, bag and report agrees on which sample a message is."""
from __future__ import annotations


def period_ns(sample_time: float) -> int:
    """T in integer nanoseconds: sample k is stamped k * T_ns exactly."""
    return int(round(sample_time * 1e9))


def sample_index(ns: int, t_ns: int) -> int:
    """k = round(stamp / T), half up (docs/ros_interface.md)."""
    return (ns + t_ns // 2) // t_ns
