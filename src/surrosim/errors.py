"""Exceptions raised by surrosim; each subclasses SurrosimError and the builtin it refines."""

from __future__ import annotations

__all__ = [
    "SurrosimError",
    "SamplingError",
    "WiringError",
    "ConvergenceError",
    "ModelFileError",
    "ScenarioError",
    "NotFittedError",
    "ValidationError",
    "LockError",
    "NotWritableError",
    "DivergenceError",
    "StudyError",
    "MissingDependencyError",
]


class SurrosimError(Exception):
    """Base class of every error surrosim raises on purpose."""


class ValidationError(SurrosimError, ValueError):
    """An argument has the wrong shape, type, range or name."""


def _listing(head: str, noun: str, problems: list[str]) -> str:
    """``head: N <noun>s:`` and one indented line per problem."""
    n = len(problems)
    lines = "\n".join(f"  - {p}" for p in problems)
    return f"{head}: {n} {noun}{'s' if n != 1 else ''}:\n{lines}"


class WiringError(SurrosimError, ValueError):
    """A System's subsystems cannot be wired as declared; lists every problem at once."""

    def __init__(self, who: str, problems: list[str]):
        self.who = who
        self.problems = list(problems)
        super().__init__(_listing(who, "wiring problem", self.problems))


class ConvergenceError(SurrosimError, RuntimeError):
    """A fixed-point loop did not converge within its iteration cap."""


class ModelFileError(SurrosimError, ValueError):
    """A saved file is corrupt, truncated, of another kind or of an unknown version."""


class ScenarioError(SurrosimError, ValueError):
    """A scenario file or scenario object is invalid; names the field and the allowed form."""


class NotFittedError(SurrosimError, ValueError, AttributeError):
    """An estimator or model was used before it was fitted (like scikit-learn's)."""


class LockError(SurrosimError, RuntimeError):
    """Another live process is writing the same study or file; names that process."""


class NotWritableError(SurrosimError, PermissionError):
    """A study or output location cannot be written (read-only, or not a directory)."""


class DivergenceError(SurrosimError, ArithmeticError):
    """A finished run's outputs hold NaN or infinity; names the model, the column and the time."""


class SamplingError(SurrosimError, RuntimeError):
    """More runs of a campaign failed than it allows; ``failed`` maps part id -> the error text."""

    def __init__(self, message: str, failed: dict[str, str]):
        super().__init__(message)
        self.failed = dict(failed)


class StudyError(SurrosimError, ValueError):
    """A study file is invalid; lists every problem at once, each naming the file and the key."""

    def __init__(self, path: str, problems: list[str]):
        self.path = path
        self.problems = list(problems)
        super().__init__(_listing(f"study file {path!r}", "problem", self.problems))


class MissingDependencyError(SurrosimError, ImportError):
    """An optional dependency (e.g. FMPy or pythonfmu, the ``fmu`` extra) is not installed; names the install command."""
