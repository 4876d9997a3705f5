"""The study engine: any multi-subsystem model, declared in one ``study.toml``, through the whole pipeline.

:class:`Study` is the typed, frozen study (``Study.from_toml``); :func:`build` runs analyze ->
sample -> fit -> assemble -> validate -> bench -> report on it. The engine imports the stages
only, never a particular model (import-linter contract). :mod:`surrosim.study.built` runs a
finished build on its own: simulate, real time, FMU export, from its recorded initial state.
"""

from .built import (
    INITIAL_FILE,
    RealtimeGSBM,
    RealtimeSetup,
    export_built_fmu,
    fmu_variables,
    initial_state,
    is_build,
    realtime_setup,
    run_scenario,
    run_scenarios,
    simulate_built,
    simulate_reference,
)
from .engine import (
    STAGES,
    BuildResult,
    bench_built,
    build_study,
    default_out,
    format_metrics,
    format_validation,
    held_out_scenarios,
    load_built_study,
    validate_built,
    write_held_out,
)
from .init import init_fmu_study, init_study
from .scenario import InputScenario, load_input_scenario, save_input_scenario
from .spec import (
    CampaignSpec,
    DecompositionSpec,
    FitSpec,
    InputSpec,
    MapOverride,
    OutputSpec,
    RealtimeSpec,
    StartSpec,
    Study,
    SystemSpec,
    ValidationSpec,
)

__all__ = ["Study", "SystemSpec", "StartSpec", "InputSpec", "OutputSpec", "CampaignSpec", "DecompositionSpec", "FitSpec",
           "ValidationSpec", "RealtimeSpec", "MapOverride", "build_study", "format_metrics", "init_study", "init_fmu_study",
           "BuildResult", "STAGES", "default_out",
           "load_built_study", "validate_built", "bench_built", "format_validation", "InputScenario", "load_input_scenario", "save_input_scenario",
           "INITIAL_FILE", "initial_state", "simulate_built", "simulate_reference", "run_scenario", "run_scenarios", "is_build",
           "RealtimeGSBM", "RealtimeSetup", "realtime_setup", "export_built_fmu",
           "fmu_variables", "held_out_scenarios", "write_held_out"]
