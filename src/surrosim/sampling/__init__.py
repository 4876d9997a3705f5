"""Sampling (paper 5.3): designs of experiments, excitation signals, parallel runs, resumable Parquet datasets.

Imports only :mod:`surrosim.system` and the shared helpers; a model is anything with
``reset``/``simulate``, a submodel is plain lists of column names.
"""

from .bench import bench_sampling
from .datasets import (
    DatasetError,
    StudyDataset,
    canonical_json,
    config_hash,
    finished_parts,
    read_dataset,
    read_part,
    write_part,
)
from .doe import Design, design, parse_ranges
from .parallel import batch, default_workers, run_tasks
from .runs import SampleRun, Scenario, resample, sample_runs, simulate_scenario
from .signals import (
    GENERATOR_KINDS,
    KIND_PARAMS,
    LOG_PARAMS,
    VARYING_KINDS,
    CampaignRun,
    InputChannel,
    bursts,
    campaign_signals,
    parameter_space,
    rate_limited,
    signal,
)
from .training import TrainingSet, lag_name, next_name, training_set

__all__ = [
    "Design", "design", "parse_ranges",
    "run_tasks", "batch", "default_workers",
    "DatasetError", "StudyDataset", "write_part", "read_part", "read_dataset", "finished_parts",
    "canonical_json", "config_hash",
    "Scenario", "SampleRun", "sample_runs", "simulate_scenario", "resample",
    "TrainingSet", "training_set", "lag_name", "next_name",
    "GENERATOR_KINDS", "VARYING_KINDS", "KIND_PARAMS", "LOG_PARAMS", "InputChannel", "CampaignRun",
    "signal", "parameter_space", "campaign_signals", "bursts", "rate_limited",
    "bench_sampling",
]
