"""The Optuna studies of a selection: in memory, or in a storage shared by several processes.

A selection runs one study per family (:func:`surrosim.surrogates.select` and
``select_step_map``).  Given a storage (a journal file on a shared file system, or a database
URL), each study is created there under a name derived from what it searches (the data, the
folds, the template, the family, the seed), so processes or machines that run the same
selection join the same studies and share their trials, and a selection run again on the same
data reads its finished trials back instead of fitting them again.

Trial budget in a shared study: trials are numbered by the storage, in the order processes
start them.  A trial is fitted only while fewer than ``n_trials`` live trials (completed, or
running in some process) have lower numbers; otherwise it is pruned at once.  So without
failures the study fits the trials ``0 .. n_trials - 1``, each once, whichever process runs
it.  A process with nothing left to start waits for the ones the others still fit, so every
process reports the same candidates: the study's first ``n_trials`` completed trials.  A trial
that failed (an interrupted process) or that has run for longer than the stale bound
(:data:`STALE_AFTER_S`, :data:`STALE_FACTOR`; a process that died) is not live: another trial
is fitted in its place, with a warning for the stale one.
"""

from __future__ import annotations

import hashlib
import logging
import time
import zlib
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import FrozenTrial, TrialState

from ..errors import ValidationError

__all__ = ["SAMPLERS", "STORAGE_FORMS", "check_storage_url", "open_storage", "make_sampler", "describe", "fingerprint",
           "study_name", "run_study", "candidate_params", "TrialSeededSampler"]

log = logging.getLogger(__name__)

#: What ``optuna_storage`` accepts, for error messages and help texts.
STORAGE_FORMS = ("a journal file ('journal:///shared/trials.log' or a plain path such as /shared/trials.log) or a "
                 "database URL (sqlite:///trials.db, postgresql://user@host/db, mysql://user@host/db)")
_RDB_SCHEMES = ("sqlite", "postgresql", "mysql", "mariadb", "oracle", "mssql")
#: Samplers by name: ``"tpe"`` (seeded TPE, each trial guided by the earlier ones) and
#: ``"random"`` (:class:`TrialSeededSampler`: a trial's parameters follow from its number).
SAMPLERS = ("tpe", "random")
#: A trial of another process still running this long after it started (and after
#: :data:`STALE_FACTOR` times the longest finished trial) is taken for abandoned: the others
#: stop waiting for it and fit another trial in its place.
STALE_AFTER_S = 600.0
STALE_FACTOR = 20.0
_POLL_S = 0.2
#: Key of the trial user attribute holding a candidate's scores.
_FIELDS = "surrosim_candidate"


def _parse(url: Any, who: str) -> tuple[str, str]:
    """``("journal", path)`` or ``("rdb", url)``; raises a ValidationError naming the forms."""
    if not isinstance(url, str) or not url.strip():
        raise ValidationError(f"{who}: {url!r} is not a storage; expected {STORAGE_FORMS}.")
    url = url.strip()
    scheme, sep, rest = url.partition("://")
    if not sep:
        return "journal", url
    scheme = scheme.lower()
    if scheme == "journal":
        if not rest:
            raise ValidationError(f"{who}: {url!r} names no journal file; expected journal:///path/trials.log.")
        return "journal", rest
    if scheme.split("+", 1)[0] in _RDB_SCHEMES:
        return "rdb", url
    raise ValidationError(f"{who}: {url!r} has the scheme {scheme!r}, which is neither 'journal' nor a database "
                          f"({', '.join(_RDB_SCHEMES)}); expected {STORAGE_FORMS}.")


def check_storage_url(url: str | None, who: str = "optuna_storage") -> None:
    """Refuse, before any work, a storage URL of no known form or a journal file in no folder.

    Parameters
    ----------
    url : str or None
        See :data:`STORAGE_FORMS`; None (in-memory studies) passes.
    who : str, default="optuna_storage"
        Name of the field in the error message (``--optuna-storage`` on the command line).

    Raises
    ------
    ValidationError
        If the form is unknown, the journal's (or SQLite database's) folder does not exist, or
        the journal's path is a folder.
    """
    if url is None:
        return
    kind, where = _parse(url, who)
    if kind == "rdb" and where.lower().startswith("sqlite:///") and where[len("sqlite:///"):] not in ("", ":memory:"):
        db = Path(where[len("sqlite:///"):].split("?", 1)[0])
        if not db.parent.is_dir():
            raise ValidationError(f"{who}: the folder {str(db.parent)!r} of the database {str(db)!r} does not exist; "
                                  f"create it first.")
    if kind == "journal":
        path = Path(where).expanduser()
        if path.is_dir():
            raise ValidationError(f"{who}: {str(path)!r} is a folder; give a journal file in it, e.g. "
                                  f"{str(path / 'trials.log')!r}.")
        if not path.parent.is_dir():
            raise ValidationError(f"{who}: the folder {str(path.parent)!r} of the journal file does not exist; "
                                  f"create it (on a file system every process can reach) first.")


def open_storage(url: str | optuna.storages.BaseStorage | None,
                 who: str = "optuna_storage") -> optuna.storages.BaseStorage | None:
    """The Optuna storage a URL names (None: in-memory studies; a storage object is returned as is).

    A journal file is opened with Optuna's :class:`~optuna.storages.journal.JournalFileBackend`
    (its default lock works on NFS); a database URL with :class:`~optuna.storages.RDBStorage`.
    """
    if url is None or isinstance(url, optuna.storages.BaseStorage):
        return url
    check_storage_url(url, who)
    kind, where = _parse(url, who)
    if kind == "journal":
        backend = optuna.storages.journal.JournalFileBackend(str(Path(where).expanduser()))
        return optuna.storages.JournalStorage(backend)
    kwargs = {"connect_args": {"timeout": 60}} if where.lower().startswith("sqlite") else {}
    try:
        return optuna.storages.RDBStorage(where, engine_kwargs=kwargs)
    except Exception as exc:   # SQLAlchemy's errors for a bad URL, a missing driver, no server
        raise ValidationError(f"{who}: cannot open the database {where!r} ({type(exc).__name__}: {exc}); expected "
                              f"{STORAGE_FORMS}.") from exc


class TrialSeededSampler(optuna.samplers.BaseSampler):
    """Random search whose draws follow from ``(seed, trial number, parameter name)`` alone.

    Trial ``k`` gets the same parameters whichever process runs it and whatever ran before, so
    a study shared by several processes evaluates the same trials as one process does.

    Parameters
    ----------
    seed : int
    """

    def __init__(self, seed: int) -> None:
        self._seed = int(seed)

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict[str, Any]:
        return {}

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial, search_space: dict[str, Any]) -> dict[str, Any]:
        return {}

    def sample_independent(self, study: optuna.Study, trial: FrozenTrial, param_name: str,
                           param_distribution: optuna.distributions.BaseDistribution) -> Any:
        entropy = [self._seed & 0xFFFFFFFF, int(trial.number), zlib.crc32(param_name.encode())]
        seed = int(np.random.SeedSequence(entropy).generate_state(1)[0])
        return optuna.samplers.RandomSampler(seed=seed).sample_independent(study, trial, param_name,
                                                                           param_distribution)


def make_sampler(kind: str, seed: int, who: str) -> optuna.samplers.BaseSampler:
    """The sampler named ``kind`` (one of :data:`SAMPLERS`), seeded with ``seed``."""
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if kind == "random":
        return TrialSeededSampler(seed)
    raise ValidationError(f"{who}: sampler = {kind!r} is not one of {list(SAMPLERS)}.")


def describe(obj: Any) -> Any:
    """A nested tuple of ``repr``-able values that fixes ``obj``: an estimator by its class and
    parameters (recursively), an array by its dtype, shape and SHA-256 of its bytes."""
    if hasattr(obj, "get_params") and not isinstance(obj, type):
        params = obj.get_params(deep=False)
        return (type(obj).__module__, type(obj).__qualname__, tuple((k, describe(params[k])) for k in sorted(params)))
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return ("array", a.dtype.str, a.shape, hashlib.sha256(a.tobytes()).hexdigest())
    if isinstance(obj, (list, tuple)):
        return (type(obj).__name__, tuple(describe(v) for v in obj))
    if isinstance(obj, dict):
        return ("dict", tuple(sorted((repr(k), describe(v)) for k, v in obj.items())))
    return repr(obj)


def fingerprint(*parts: Any) -> str:
    """Hex SHA-256 of :func:`describe` of ``parts``: equal for equal data, estimators and settings."""
    return hashlib.sha256(repr(describe(parts)).encode()).hexdigest()


def study_name(prefix: str, family: str, seed: int, digest: str) -> str:
    """``surrosim:<prefix>:<family>:seed<seed>:<16 hex digits>``, the shared study's name."""
    return f"surrosim:{prefix}:{family}:seed{int(seed)}:{digest[:16]}"


def _to_attr(fields: dict[str, Any]) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in fields.items()}


def _from_attr(fields: dict[str, Any]) -> dict[str, Any]:
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in fields.items()}


def run_study(who: str, objective: Callable[[optuna.Trial], dict[str, Any]], *, sampler: optuna.samplers.BaseSampler,
              n_trials: int | None, timeout: float | None, storage: optuna.storages.BaseStorage | None = None,
              name: str | None = None) -> list[tuple[FrozenTrial, dict[str, Any]]]:
    """Run one family's study; its finished trials in number order, each with its candidate fields.

    Parameters
    ----------
    who : str
        Caller, for messages.
    objective : callable
        ``objective(trial) -> fields``: a candidate's fields, ``fields["score"]`` minimised.
    sampler : optuna.samplers.BaseSampler
    n_trials : int or None
        Trials of the study (shared ones included); None: as many as ``timeout`` allows.
    timeout : float or None
        Seconds this process spends starting trials.
    storage : optuna.storages.BaseStorage or None, default=None
        None: an in-memory study of this process alone.
    name : str or None, default=None
        The study's name in ``storage``.

    Returns
    -------
    list of (FrozenTrial, dict)
        The first ``n_trials`` completed trials by number (every one without a budget), in
        number order, with their fields.
    """
    shared = storage is not None and n_trials is not None

    def wrapped(trial: optuna.Trial) -> float:
        if shared:
            before = [t for t in _alive(who, trial.study, warn=False) if t.number < trial.number]
            if len(before) >= n_trials:   # other processes hold the whole budget
                trial.study.stop()
                raise optuna.TrialPruned(f"trial {trial.number}: the study holds its {n_trials} trials")
        fields = objective(trial)
        trial.set_user_attr(_FIELDS, _to_attr(fields))
        return fields["score"]

    study = optuna.create_study(direction="minimize", sampler=sampler, storage=storage, study_name=name,
                                load_if_exists=storage is not None)
    if not shared:
        study.optimize(wrapped, n_trials=n_trials, timeout=timeout)
    else:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            alive = _alive(who, study, warn=True)[:n_trials]
            left = None if end is None else end - time.monotonic()
            if len(alive) < n_trials and (left is None or left > 0):
                study.optimize(wrapped, n_trials=n_trials - len(alive), timeout=left)
                continue
            if all(t.state == TrialState.COMPLETE for t in alive):
                break
            time.sleep(_POLL_S)   # another process still fits one of the budget's trials
    done = sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.number)
    done = done if n_trials is None else done[:n_trials]
    return [(t, _from_attr(t.user_attrs[_FIELDS])) for t in done]


def _alive(who: str, study: optuna.Study, *, warn: bool) -> list[FrozenTrial]:
    """Completed trials and those running for less than the stale bound, in number order.

    A trial that failed (its process raised, or was interrupted) or was left running by a
    process that died is not alive: another trial is fitted in its place.
    """
    trials = study.get_trials(deepcopy=False)
    longest = max((t.duration.total_seconds() for t in trials if t.duration is not None), default=0.0)
    stale_after = max(STALE_AFTER_S, STALE_FACTOR * longest)
    now = datetime.now()
    out, stale = [], []
    for t in trials:
        if t.state == TrialState.RUNNING and t.datetime_start is not None \
                and (now - t.datetime_start).total_seconds() >= stale_after:
            stale.append(t.number)
        elif t.state in (TrialState.COMPLETE, TrialState.RUNNING):
            out.append(t)
    if stale and warn:
        log.warning("%s: study %r: trials %s have run for over %.0f s, in a process that seems to have stopped; "
                    "other trials are fitted in their place.", who, study.study_name, stale, stale_after)
    return sorted(out, key=lambda t: t.number)


def candidate_params(suggest: Callable[[Any], dict[str, Any]], trial: FrozenTrial) -> dict[str, Any]:
    """The parameters ``suggest`` gave a finished trial, replayed from its stored values."""
    return suggest(optuna.trial.FixedTrial(dict(trial.params), number=trial.number))

