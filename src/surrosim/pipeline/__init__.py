"""The pipeline: the stages applied to the bundled vehicle, into a study directory.

Each module holds one stage's driver; the CLI calls one function per command.
"""

from .analyze import LAG_OUTPUTS, VEHICLE_THRESHOLD, VehicleAnalysis, analyze_vehicle
from .sample import SampleResult, sample_vehicle, submodel_columns

__all__ = ["VehicleAnalysis", "analyze_vehicle", "VEHICLE_THRESHOLD", "LAG_OUTPUTS",
           "SampleResult", "sample_vehicle", "submodel_columns"]

from .fit import FitResult, bench_fit_latency, fit_vehicle, load_fitted  # noqa: E402

__all__ += ["FitResult", "fit_vehicle", "load_fitted", "bench_fit_latency"]

from .assemble import VehicleGSBM, assemble_vehicle, compare_to_reference, simulate_gsbm  # noqa: E402

__all__ += ["assemble_vehicle", "VehicleGSBM", "simulate_gsbm", "compare_to_reference"]

from .build import build_vehicle  # noqa: E402
from .fmu import export_vehicle_fmu  # noqa: E402
from .handover import VehicleHandover, guarded_vehicle  # noqa: E402

__all__ += ["export_vehicle_fmu", "build_vehicle", "VehicleHandover", "guarded_vehicle"]
