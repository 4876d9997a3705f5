"""What a process that only loads and runs a model imports: not the model selection.

Every real-time start and `surrosim simulate --model` pays its imports before the first step;
Optuna, the cross-validation and k-means belong to fitting.
"""

from __future__ import annotations

import json
import subprocess
import sys

_FIT_ONLY = ("optuna", "surrosim.surrogates.selection", "surrosim.surrogates.studies", "sklearn.cluster")


def test_loading_and_running_a_model_does_not_import_the_model_selection():
    code = ("import json, sys\n"
            "import surrosim.gsbm, surrosim.realtime, surrosim.vehicle, surrosim.pipeline.assemble, "
            "surrosim.pipeline.handover, surrosim.study.built\n"
            f"print(json.dumps([m for m in {_FIT_ONLY!r} if m in sys.modules]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_the_selection_is_still_there_on_first_use():
    code = ("import json, sys\n"
            "from surrosim.surrogates import select_step_map, check_storage_url\n"
            "import surrosim.surrogates as s\n"
            "print(json.dumps([select_step_map.__module__, check_storage_url.__module__, 'optuna' in sys.modules,"
            " 'select' in dir(s)]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == ["surrosim.surrogates.selection",
                                                               "surrosim.surrogates.studies", True, True]
