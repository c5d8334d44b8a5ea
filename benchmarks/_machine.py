"""The machine a benchmark ran on, for its results JSON (shared by the benchmark scripts; the
description itself lives in uniwam_sim.machine, which evaluation results use too)."""

from uniwam_sim.machine import cpu_model, describe

__all__ = ["cpu_model", "describe"]
