"""The global surrogate-based model (paper Figures 7-8): step maps in cascade as a drop-in model.

:class:`GSBM` chains one fitted StepMap per submodel in the decomposition's order behind the
reference model's step protocol; its step is one compiled, allocation-free call.  It carries
its training :class:`Envelope` and saves to one safe, hashed file.
"""

from .cascade import GSBM, GSBMState, Stage, check_paced
from .envelope import Envelope, Excursion
from .files import FILE_KIND, FORMAT_VERSION, load_gsbm, model_hash, save_gsbm

__all__ = ["GSBM", "GSBMState", "Stage", "Envelope", "Excursion", "save_gsbm", "load_gsbm", "model_hash",
           "FILE_KIND", "FORMAT_VERSION", "check_paced"]
