"""Evaluation: accuracy (PRE, paper eq. 1) in free run, and timing benchmarks of any Model."""

from .bench import (
           BATCH_SIZES,
           Latency,
           StepTiming,
           batch_scaling,
           bench_batch,
           bench_steps,
           latency,
           sample_steps,
           startup,
           startups,
           time_calls,
)
from .metrics import DEFAULT_FLOORS, PreSummary, pre_series, pre_summary
from .resting import REST_TOLERANCE, RestingCheck, format_resting, perturbed_starts, resting_check

__all__ = ["pre_series", "pre_summary", "PreSummary", "DEFAULT_FLOORS", "bench_steps", "bench_batch", "batch_scaling", "BATCH_SIZES", "startup", "startups", "StepTiming",
           "sample_steps", "time_calls", "Latency", "latency", "REST_TOLERANCE", "RestingCheck", "resting_check", "perturbed_starts", "format_resting"]
