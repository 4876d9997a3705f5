"""Excitation signals for system identification: one signal against time per external input.

A training campaign excites every external input of a model with signals of several kinds
(steps, ramps, sines, chirps, APRBS, band-limited noise), or holds it at one level per run
(``constant``: a parameter exported as an input, such as a stiffness). Each kind has a few unit-free
parameters (amplitudes as fractions of the channel's half-range, offsets as fractions of its
range, level spans of steps and APRBS as fractions of the way from rest to each end of the range,
hold times in s, frequencies in Hz), so one space-filling design per kind
(:func:`surrosim.sampling.design`) covers every channel. Every time-varying signal starts at
the channel's resting value; every signal stays inside its physical range and respects its
rate limit.
"""

from __future__ import annotations

import keyword
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from scipy.fft import irfft, next_fast_len, rfft, rfftfreq
from scipy.signal import chirp as _scipy_chirp

from .._checks import did_you_mean
from ..errors import ValidationError
from .doe import METHODS, design
from .runs import Scenario

__all__ = [
    "GENERATOR_KINDS", "VARYING_KINDS", "KIND_PARAMS", "LOG_PARAMS", "MAX_STEPS",
    "InputChannel", "CampaignRun", "signal", "parameter_space", "campaign_signals", "bursts", "rate_limited",
]

#: The kinds that move an input during a run (an input's default kinds).
VARYING_KINDS = ("steps", "ramps", "sine", "chirp", "aprbs", "smooth")
#: Every kind: the time-varying ones and ``constant`` (one level held over the whole run).
GENERATOR_KINDS = VARYING_KINDS + ("constant",)

#: The parameters of each kind, in the order of its design's columns.
KIND_PARAMS: dict[str, tuple[str, ...]] = {
    "steps": ("delay", "hold_min", "hold_max", "span"),
    "ramps": ("delay", "ramp_min", "ramp_max", "hold_min", "hold_max"),
    "sine": ("delay", "fade", "offset", "amplitude", "f", "phase"),
    "chirp": ("delay", "fade", "offset", "amplitude", "f0", "f1"),
    "aprbs": ("delay", "hold_min", "hold_max", "span"),
    "smooth": ("delay", "fade", "offset", "amplitude", "cutoff"),
    "constant": ("level",),
}

#: Parameters that a campaign draws log-uniformly (the design is drawn over their log10).
LOG_PARAMS = frozenset({"f", "f0", "f1", "cutoff"})

#: Largest number of steps ``duration / dt`` of one signal (an hour at 1 kHz).
MAX_STEPS = 3_600_000

# Parameters that may be left out of ``params`` in :func:`signal`, and their values then.
_DEFAULTS = {"delay": 0.0, "fade": 0.0, "offset": 0.5, "amplitude": 1.0, "phase": 0.0, "span": 1.0}
# (smaller, larger) pairs: the smaller may not exceed the larger.
_PAIRS = (("hold_min", "hold_max"), ("ramp_min", "ramp_max"))
_F_MAX = 5.0            # Hz, top of the default frequency band
_PER_PERIOD = 10        # samples per period at least, at the top of the default band


def _real(x: object) -> float | None:
    """``x`` as a finite float, or None if it is not a finite real number (bools are not)."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return None
    try:
        v = float(x)
    except (TypeError, ValueError, OverflowError):
        return None
    return v if math.isfinite(v) else None


def _check_kind(who: str, kind: object) -> str:
    if not isinstance(kind, str) or kind not in GENERATOR_KINDS:
        hint = did_you_mean(kind, GENERATOR_KINDS) if isinstance(kind, str) else ""
        raise ValidationError(f"{who}: kind = {kind!r} is not one of {list(GENERATOR_KINDS)}{hint}")
    return kind


def _check_time(who: str, duration: object, dt: object) -> int:
    """Validate ``duration`` and ``dt`` (s) and return the number of samples ``round(duration/dt) + 1``."""
    d, h = _real(duration), _real(dt)
    problems = []
    if d is None or d <= 0:
        problems.append(f"duration = {duration!r} must be a finite number of seconds > 0")
    if h is None or h <= 0:
        problems.append(f"dt = {dt!r} must be a finite number of seconds > 0")
    if problems:
        raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
    steps = d / h
    if not steps <= MAX_STEPS:
        raise ValidationError(f"{who}: duration / dt = {d:g} / {h:g} = {steps:.6g} steps; "
                              f"at most {MAX_STEPS} steps are allowed (shorten the run or raise dt).")
    if round(steps) < 1:
        raise ValidationError(f"{who}: duration = {d:g} s is shorter than one step dt = {h:g} s; "
                              "expected duration >= dt.")
    return int(round(steps)) + 1


@dataclass(frozen=True)
class InputChannel:
    """One external input of a model, as excitation signals see it.

    Parameters
    ----------
    name : str
        Column name of the input (a snake_case identifier).
    low, high : float
        Physical range; finite, ``low < high``. Every signal stays inside it.
    rate_limit : float or None, default=None
        Largest ``|du/dt|`` in units per second (> 0), applied by a causal slew limiter;
        ``None`` means no limit.
    rest : float or None, default=None
        Value at rest, where every signal starts; inside ``[low, high]``. ``None`` means
        ``0.0`` if ``low <= 0 <= high``, else ``low``.
    kinds : tuple of str, default=VARYING_KINDS
        The generators that may excite this input (a non-empty subset of
        :data:`GENERATOR_KINDS`, without repeats); by default the six time-varying ones.

    Raises
    ------
    ValidationError
        Listing every bad field at once.
    """

    name: str
    low: float
    high: float
    rate_limit: float | None = None
    rest: float | None = None
    kinds: tuple[str, ...] = VARYING_KINDS

    def __post_init__(self) -> None:
        problems = []
        name = self.name
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            problems.append(f"name {name!r} is not a valid identifier (expected snake_case, e.g. 'throttle')")
        lo, hi = _real(self.low), _real(self.high)
        if lo is None:
            problems.append(f"low = {self.low!r} must be a finite number")
        if hi is None:
            problems.append(f"high = {self.high!r} must be a finite number")
        if lo is not None and hi is not None and not lo < hi:
            problems.append(f"low = {lo:g} and high = {hi:g} need low < high")
        rate = None
        if self.rate_limit is not None:
            rate = _real(self.rate_limit)
            if rate is None or rate <= 0:
                problems.append(f"rate_limit = {self.rate_limit!r} must be None or a finite number > 0 (units/s)")
        rest = None
        if self.rest is not None:
            rest = _real(self.rest)
            if rest is None:
                problems.append(f"rest = {self.rest!r} must be None or a finite number")
            elif lo is not None and hi is not None and lo < hi and not lo <= rest <= hi:
                problems.append(f"rest = {rest:g} is outside [low, high] = [{lo:g}, {hi:g}]")
        kinds = self.kinds
        if isinstance(kinds, str) or not isinstance(kinds, Sequence):
            problems.append(f"kinds = {kinds!r} must be a tuple of kind names from {list(GENERATOR_KINDS)}")
            kinds = ()
        else:
            kinds = tuple(kinds)
            if not kinds:
                problems.append(f"kinds is empty; give at least one of {list(GENERATOR_KINDS)}")
            for k in kinds:
                if k not in GENERATOR_KINDS:
                    hint = did_you_mean(k, GENERATOR_KINDS) if isinstance(k, str) else ""
                    problems.append(f"kinds has {k!r}, which is not one of {list(GENERATOR_KINDS)}{hint}")
            dup = sorted({k for k in kinds if isinstance(k, str) and kinds.count(k) > 1})
            if dup:
                problems.append(f"kinds repeats {dup}; name each kind once")
        if problems:
            raise ValidationError(f"InputChannel {name!r}: " + "; ".join(problems) + ".")
        if rest is None:
            rest = 0.0 if lo <= 0.0 <= hi else lo
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)
        object.__setattr__(self, "rate_limit", rate)
        object.__setattr__(self, "rest", rest)
        object.__setattr__(self, "kinds", kinds)


def _domain_problem(kind: str, name: str, v: float, duration: float, dt: float) -> str | None:
    """Why the value ``v`` of parameter ``name`` cannot be used, or None if it can."""
    nyq = 0.5 / dt
    if name == "delay" and not 0.0 <= v < duration:
        return f"delay = {v:g} s must be in [0, duration) = [0, {duration:g}) s"
    if name == "fade" and not 0.0 <= v <= duration:
        return f"fade = {v:g} s must be in [0, duration] = [0, {duration:g}] s"
    if name == "span" and not 0.0 < v <= 1.0:
        return f"span = {v:g} must be in (0, 1] (the fraction of the way from rest to each end of the range)"
    if name in ("offset", "amplitude", "level") and not 0.0 <= v <= 1.0:
        what = "the half-range" if name == "amplitude" else "the range"
        return f"{name} = {v:g} must be in [0, 1] (a fraction of {what})"
    if name in LOG_PARAMS and not 0.0 < v < nyq:
        return f"{name} = {v:g} Hz must be in (0, {nyq:g}) Hz (below the Nyquist frequency 0.5/dt)"
    if name == "ramp_min" and not v >= dt:
        return f"ramp_min = {v:g} s must be >= dt = {dt:g} s"
    if name == "hold_min":
        if kind in ("steps", "aprbs") and not v >= dt:
            return f"hold_min = {v:g} s must be >= dt = {dt:g} s"
        if kind == "ramps" and not v >= 0.0:
            return f"hold_min = {v:g} s must be >= 0 s"
    return None


def _check_params(kind: str, params: object, duration: float, dt: float) -> dict[str, float]:
    """Validate ``params`` for ``kind``; fill the defaults; return name -> float in KIND_PARAMS order."""
    who = f"signal({kind!r})"
    if not isinstance(params, Mapping):
        raise ValidationError(f"{who}: params must be a mapping name -> number, got {type(params).__name__}.")
    names = KIND_PARAMS[kind]
    problems = []
    for key in params:
        if key not in names:
            hint = did_you_mean(key, names) if isinstance(key, str) else ""
            problems.append(f"params[{key!r}] is not a parameter of {kind!r} (expected some of {list(names)}){hint}")
    out: dict[str, float] = {}
    for name in names:
        if name not in params:
            if name in _DEFAULTS:
                out[name] = _DEFAULTS[name]
            else:
                problems.append(f"params[{name!r}] is missing")
            continue
        v = _real(params[name])
        if v is None:
            problems.append(f"params[{name!r}] = {params[name]!r} must be a finite number")
            continue
        why = _domain_problem(kind, name, v, duration, dt)
        if why:
            problems.append(why)
        out[name] = v
    for a, b in _PAIRS:
        if a in out and b in out and out[a] > out[b]:
            problems.append(f"{a} = {out[a]:g} s exceeds {b} = {out[b]:g} s; expected {a} <= {b}")
    if problems:
        raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
    return out


@njit(nogil=True)
def _slew(x, max_step):  # pragma: no cover - compiled
    """Causal slew limiter: y[0] = x[0], then y moves toward x by at most ``max_step`` a sample."""
    y = np.empty_like(x)
    y[0] = x[0]
    for k in range(1, x.shape[0]):
        d = x[k] - y[k - 1]
        if d > max_step:
            y[k] = y[k - 1] + max_step
        elif d < -max_step:
            y[k] = y[k - 1] - max_step
        else:
            y[k] = x[k]
    return y


def _fade(tau: np.ndarray, fade: float) -> np.ndarray:
    """Raised-cosine weight from 0 at ``tau = 0`` to 1 at ``tau = fade`` (all ones for fade 0)."""
    if fade <= 0.0:
        return np.ones_like(tau)
    return np.where(tau < fade, 0.5 * (1.0 - np.cos(np.pi * np.clip(tau, 0.0, fade) / fade)), 1.0)


def _n_segments(n: int, shortest: int) -> int:
    """Segments of at least ``shortest`` samples needed to cover ``n`` samples, plus one."""
    return n // max(1, shortest) + 2


def _spanned(p, lo, hi, rest):
    """The levels' interval: ``span`` of the way from rest to each end of the range."""
    return rest - p["span"] * (rest - lo), rest + p["span"] * (hi - rest)


def _gen_steps(n, tau, p, lo, hi, rest, dt, rng):
    lo, hi = _spanned(p, lo, hi, rest)
    m = _n_segments(n, round(p["hold_min"] / dt))
    holds = rng.uniform(p["hold_min"], p["hold_max"], m)
    ns = np.maximum(1, np.rint(holds / dt)).astype(np.int64)
    levels = rng.uniform(lo, hi, m)
    return np.repeat(levels, ns)[:n]


def _gen_aprbs(n, tau, p, lo, hi, rest, dt, rng):
    lo, hi = _spanned(p, lo, hi, rest)
    clock = p["hold_min"]
    k_max = max(1, math.floor(p["hold_max"] / clock * (1.0 + 1e-12)))
    m = _n_segments(n, round(clock / dt))
    mult = rng.integers(1, k_max + 1, m)
    ns = np.maximum(1, np.rint(mult * clock / dt)).astype(np.int64)
    used = int(np.count_nonzero(np.cumsum(ns) - ns < n))
    # one level in each of `used` equal strata of the range, in random order (Nelles' APRBS)
    u = (rng.permutation(used) + rng.random(used)) / used
    levels = lo + u * (hi - lo)
    return np.repeat(levels, ns[:used])[:n]


def _gen_ramps(n, tau, p, lo, hi, rest, dt, rng):
    span = float(tau[-1])
    m = int(span / (p["ramp_min"] + p["hold_min"])) + 2
    ramps = rng.uniform(p["ramp_min"], p["ramp_max"], m)
    holds = rng.uniform(p["hold_min"], p["hold_max"], m)
    levels = rng.uniform(lo, hi, m)
    steps = np.empty(2 * m)
    steps[0::2], steps[1::2] = ramps, holds
    times = np.concatenate(([0.0], np.cumsum(steps)))
    values = np.concatenate(([rest], np.repeat(levels, 2)))
    return np.interp(tau, times, values)


def _centre_amp(p, lo, hi):
    return lo + p["offset"] * (hi - lo), p["amplitude"] * 0.5 * (hi - lo)


def _gen_sine(n, tau, p, lo, hi, rest, dt, rng):
    c, a = _centre_amp(p, lo, hi)
    return c + a * np.sin(2.0 * np.pi * p["f"] * tau + p["phase"])


def _gen_chirp(n, tau, p, lo, hi, rest, dt, rng):
    c, a = _centre_amp(p, lo, hi)
    t1 = max(float(tau[-1]), dt)   # the sweep ends at the last sample
    return c + a * _scipy_chirp(tau, p["f0"], t1, p["f1"], method="logarithmic", phi=-90.0)


def _gen_smooth(n, tau, p, lo, hi, rest, dt, rng):
    c, a = _centre_amp(p, lo, hi)
    if n == 1:
        return np.full(1, c)
    fc = p["cutoff"]
    # white noise through |H|^2 of a 4th-order Butterworth low-pass (zero phase, as filtfilt),
    # computed on a longer record so the circular wrap-around never reaches the kept samples
    pad = min(n, int(math.ceil(4.0 / (fc * dt))))
    nfft = next_fast_len(n + pad, real=True)
    gain = 1.0 / (1.0 + (rfftfreq(nfft, dt) / fc) ** 8)
    z = irfft(rfft(rng.standard_normal(nfft)) * gain, nfft)[:n]
    zmin, zmax = z.min(), z.max()
    z = 2.0 * (z - zmin) / (zmax - zmin) - 1.0 if zmax > zmin else np.zeros(n)
    return c + a * z


def _gen_constant(n, tau, p, lo, hi, rest, dt, rng):
    return np.full(n, lo + p["level"] * (hi - lo))


_GENERATORS = {"steps": _gen_steps, "ramps": _gen_ramps, "sine": _gen_sine,
               "chirp": _gen_chirp, "aprbs": _gen_aprbs, "smooth": _gen_smooth, "constant": _gen_constant}
_FADED = ("sine", "chirp", "smooth")


def signal(kind: str, params: Mapping[str, float], duration: float, dt: float, channel: InputChannel,
           rng: np.random.Generator) -> np.ndarray:
    """One excitation signal for ``channel``, sampled at ``t = 0, dt, ..., duration``.

    Parameters
    ----------
    kind : {"steps", "ramps", "sine", "chirp", "aprbs", "smooth", "constant"}
        The generator; it must be one of ``channel.kinds``. See the docs' table for what each
        does and its parameters (:data:`KIND_PARAMS`). ``constant`` is ``low + level * (high -
        low)`` at every sample, the first included: a level held over the whole run.
    params : mapping of str to float
        The generator's parameters. ``delay`` (s, default 0), ``fade`` (s, default 0),
        ``offset`` (default 0.5), ``amplitude`` (default 1) and ``phase`` (rad, default 0) may
        be left out; the others are required.
    duration, dt : float
        Length of the signal and its interval (s); at most :data:`MAX_STEPS` steps.
    channel : InputChannel
        The input: range, rate limit and resting value.
    rng : numpy.random.Generator
        Source of the random levels, hold times and noise (``sine`` and ``chirp`` draw nothing).

    Returns
    -------
    ndarray of shape (round(duration / dt) + 1,), float64
        Starts at ``channel.rest`` (but ``constant``); stays at rest until ``delay``; inside ``[low, high]``;
        its steps are at most ``rate_limit * dt``.

    Raises
    ------
    ValidationError
        On a bad kind, time grid, channel, rng or parameter (every parameter problem at once).
    """
    kind = _check_kind("signal", kind)
    if not isinstance(channel, InputChannel):
        raise ValidationError(f"signal: channel must be an InputChannel, got {type(channel).__name__}.")
    if kind not in channel.kinds:
        raise ValidationError(f"signal: kind {kind!r} is not among channel {channel.name!r}'s kinds "
                              f"{list(channel.kinds)}.")
    n_samples = _check_time("signal", duration, dt)
    if not isinstance(rng, np.random.Generator):
        raise ValidationError(f"signal: rng must be a numpy.random.Generator "
                              f"(np.random.default_rng(seed)), got {type(rng).__name__}.")
    duration, dt = float(duration), float(dt)
    p = _check_params(kind, params, duration, dt)
    lo, hi, rest = channel.low, channel.high, channel.rest
    k0 = 0 if kind == "constant" else max(1, math.ceil(p["delay"] / dt - 1e-9))
    u = np.full(n_samples, rest, dtype=np.float64)
    if k0 < n_samples:
        tau = np.arange(k0, n_samples) * dt - p.get("delay", 0.0)
        g = _GENERATORS[kind](n_samples - k0, tau, p, lo, hi, rest, dt, rng)
        if kind in _FADED:
            g = rest + _fade(tau, p["fade"]) * (g - rest)
        u[k0:] = g
    np.clip(u, lo, hi, out=u)
    if channel.rate_limit is not None:
        u = _slew(u, channel.rate_limit * dt)
    return u


def rate_limited(u: np.ndarray, channel: InputChannel, dt: float) -> np.ndarray:
    """``u`` clipped to the channel's range and slewed to its rate limit (steps at most
    ``rate_limit * dt``; unchanged but for the clip when it has none)."""
    out = np.clip(np.asarray(u, dtype=np.float64), channel.low, channel.high)
    return _slew(out, channel.rate_limit * float(dt)) if channel.rate_limit is not None else out


def bursts(u: np.ndarray, channel: InputChannel, dt: float, rng: np.random.Generator, *, duty: float,
           hold_min: float, hold_max: float) -> np.ndarray:
    """``u`` acting in bursts: held at ``channel.rest`` between them, within the rate limit.

    Time is cut into segments of seeded lengths, uniform in ``[hold_min, hold_max]`` s; each is
    a burst (``u`` passes) with probability ``duty``, else a pause (the channel's rest value).
    The first segment is a pause. Inputs that act against each other (a brake and an
    accelerator) or that drive an integrating state to a bound make a campaign sample the
    states each one reaches alone; bursts of one while another rests sample the states one
    input leaves behind under the other (braking from speed).

    Parameters
    ----------
    u : ndarray of shape (T,)
        A signal of the channel (:func:`signal`).
    channel : InputChannel
    dt : float
        Interval of ``u`` (s).
    rng : numpy.random.Generator
        Source of the segment lengths and of which segments are bursts.
    duty : float
        Probability that a segment is a burst, in ``[0, 1]``.
    hold_min, hold_max : float
        Shortest and longest segment (s), ``dt <= hold_min <= hold_max``.

    Returns
    -------
    ndarray of shape (T,)
        In ``[low, high]``, starting at rest, steps at most ``rate_limit * dt``.

    Raises
    ------
    ValidationError
        On a bad signal, duty or hold times.
    """
    x = np.asarray(u, dtype=np.float64)
    problems = []
    if x.ndim != 1 or x.size == 0 or not np.all(np.isfinite(x)):
        problems.append("u must be a non-empty 1-D array of finite values")
    d, lo_h, hi_h, step = _real(duty), _real(hold_min), _real(hold_max), _real(dt)
    if d is None or not 0.0 <= d <= 1.0:
        problems.append(f"duty = {duty!r} must be in [0, 1]")
    if step is None or step <= 0:
        problems.append(f"dt = {dt!r} must be a finite number > 0 (s)")
    if lo_h is None or hi_h is None or step is None or not step <= lo_h <= hi_h:
        problems.append(f"hold_min = {hold_min!r} and hold_max = {hold_max!r} must satisfy dt <= hold_min <= hold_max (s)")
    if problems:
        raise ValidationError(f"bursts ({channel.name}): " + "; ".join(problems) + ".")
    n = x.size
    m = _n_segments(n, round(lo_h / step))
    ns = np.maximum(1, np.rint(rng.uniform(lo_h, hi_h, m) / step)).astype(np.int64)
    on = rng.random(m) < d
    on[0] = False
    gate = np.repeat(on, ns)[:n]
    return rate_limited(np.where(gate, x, channel.rest), channel, step)


def _band(duration: float, dt: float | None) -> tuple[float, float]:
    """The default frequency band (Hz): up to 5 Hz (and 10 samples a period), down to 2 periods a run."""
    f_hi = _F_MAX if dt is None else min(_F_MAX, 1.0 / (_PER_PERIOD * dt))
    return min(2.0 / duration, f_hi / 10.0), f_hi


def parameter_space(kind: str, duration: float, *, dt: float | None = None) -> dict[str, tuple[float, float]]:
    """The ranges from which a campaign draws the parameters of ``kind``.

    Parameters
    ----------
    kind : {"steps", "ramps", "sine", "chirp", "aprbs", "smooth", "constant"}
        The generator.
    duration : float
        Length of a run (s); hold, ramp, delay and fade times scale with it.
    dt : float or None, default=None
        Interval (s). When given, hold and ramp times are at least ``dt`` and frequencies at
        most ``0.1 / dt`` (ten samples a period); otherwise frequencies reach 5 Hz.

    Returns
    -------
    dict of str to (float, float)
        ``name -> (lo, hi)`` with ``lo < hi``, in :data:`KIND_PARAMS` order. ``offset`` is a
        fraction of the range, ``amplitude`` of the half-range, times are in s, frequencies
        in Hz (drawn log-uniformly by :func:`campaign_signals`, see :data:`LOG_PARAMS`).
    """
    kind = _check_kind("parameter_space", kind)
    d = _real(duration)
    if d is None or d <= 0:
        raise ValidationError(f"parameter_space: duration = {duration!r} must be a finite number of seconds > 0.")
    h = 0.0
    if dt is not None:
        h = _real(dt)
        if h is None or h <= 0:
            raise ValidationError(f"parameter_space: dt = {dt!r} must be None or a finite number of seconds > 0.")
    f_lo, f_hi = _band(d, None if dt is None else h)
    f_mid = math.sqrt(f_lo * f_hi)

    def short(frac_lo, frac_hi, k):   # a time range in s, floored at k and 2k steps
        return (max(d * frac_lo, k * h), max(d * frac_hi, 2 * k * h))

    common = {"delay": (0.0, d / 20.0)}
    wave = {"fade": (0.0, d / 20.0), "offset": (0.0, 1.0), "amplitude": (0.05, 1.0)}
    spaces = {
        "steps": {"hold_min": short(1 / 200, 1 / 50, 1), "hold_max": short(1 / 50, 1 / 10, 2), "span": (0.1, 1.0)},
        "aprbs": {"hold_min": short(1 / 200, 1 / 50, 1), "hold_max": short(1 / 50, 1 / 10, 2), "span": (0.1, 1.0)},
        "ramps": {"ramp_min": short(1 / 200, 1 / 50, 1), "ramp_max": short(1 / 50, 1 / 10, 2),
                  "hold_min": (0.0, max(d / 100, h)), "hold_max": short(1 / 100, 1 / 20, 1)},
        "sine": {**wave, "f": (f_lo, f_hi), "phase": (0.0, 2.0 * math.pi)},
        "chirp": {**wave, "f0": (f_lo, f_mid), "f1": (f_mid, f_hi)},
        "smooth": {**wave, "cutoff": (min(5.0 / d, f_hi / 5.0), f_hi)},
        "constant": {"level": (0.0, 1.0)},
    }
    space = {**common, **spaces[kind]}
    return {name: (float(space[name][0]), float(space[name][1])) for name in KIND_PARAMS[kind]}


@dataclass(frozen=True, eq=False)
class CampaignRun:
    """One run of a training campaign: the signals of every input channel against time.

    Attributes
    ----------
    id : str
        ``run-000``, ``run-001``, ...
    inputs : ndarray of shape (T, n_channels), float64
        Column ``c`` is channel ``c``'s signal at ``t_k = k * dt``.
    kinds : dict of str to str
        Channel name -> generator kind.
    params : dict of str to dict of str to float
        Channel name -> the generator's parameters (every one, defaults included).
    seed : int
        The run's seed. Channel ``c``'s signal was drawn with
        ``np.random.default_rng(np.random.SeedSequence(seed).spawn(n_channels)[c])``.
    names : tuple of str
        The channels' names in column order (default: the order of ``kinds``).
    dt : float or None
        Interval of ``inputs`` (s).
    """

    id: str
    inputs: np.ndarray
    kinds: Mapping[str, str]
    params: Mapping[str, Mapping[str, float]]
    seed: int
    names: tuple[str, ...] = field(default=())
    dt: float | None = None

    def __post_init__(self) -> None:
        if not self.names:
            object.__setattr__(self, "names", tuple(self.kinds))

    def to_scenario(self) -> Scenario:
        """This run as a :class:`Scenario` for :func:`sample_runs`; kinds and parameters go to ``meta``."""
        meta = {"excitation": {n: {"kind": self.kinds[n], "params": dict(self.params[n])} for n in self.names}}
        return Scenario(self.id, self.inputs, seed=self.seed, dt=self.dt, meta=meta)


def _check_spaces(spaces: object, duration: float, dt: float) -> dict[str, dict[str, tuple[float, float]]]:
    """Validate ``spaces`` overrides: kind -> param -> (lo, hi) or a number; return them as ranges."""
    who = "campaign_signals"
    if spaces is None:
        return {}
    if not isinstance(spaces, Mapping):
        raise ValidationError(f"{who}: spaces must be a mapping kind -> {{param: (lo, hi) or value}}, "
                              f"got {type(spaces).__name__}.")
    problems: list[str] = []
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for kind, over in spaces.items():
        if kind not in GENERATOR_KINDS:
            hint = did_you_mean(kind, GENERATOR_KINDS) if isinstance(kind, str) else ""
            problems.append(f"spaces has kind {kind!r}, not one of {list(GENERATOR_KINDS)}{hint}")
            continue
        if not isinstance(over, Mapping):
            problems.append(f"spaces[{kind!r}] must be a mapping param -> (lo, hi) or value")
            continue
        names = KIND_PARAMS[kind]
        out[kind] = {}
        for name, r in over.items():
            if name not in names:
                hint = did_you_mean(name, names) if isinstance(name, str) else ""
                problems.append(f"spaces[{kind!r}] has {name!r}, not a parameter of {kind!r} "
                                f"(expected some of {list(names)}){hint}")
                continue
            single = _real(r)
            if single is not None:
                a = b = single
            else:
                try:
                    a, b = (_real(v) for v in r)
                except (TypeError, ValueError):
                    a = b = None
                if a is None or b is None or not a <= b:
                    problems.append(f"spaces[{kind!r}][{name!r}] = {r!r} must be a number or a pair "
                                    "(lo, hi) of finite numbers with lo <= hi")
                    continue
            why = [w for w in (_domain_problem(kind, name, v, duration, dt) for v in (a, b)) if w]
            if why:
                problems.append(f"spaces[{kind!r}][{name!r}]: {why[0]}")
                continue
            out[kind][name] = (a, b)
    if problems:
        raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
    return out


def _space(kind: str, duration: float, dt: float, over: Mapping[str, tuple[float, float]]
           ) -> dict[str, tuple[float, float]]:
    space = {**parameter_space(kind, duration, dt=dt), **over}
    for a, b in _PAIRS:
        if a in space and space[a][1] > space[b][0]:
            raise ValidationError(
                f"campaign_signals: for {kind!r}, {a} may reach {space[a][1]:g} s but {b} may be as small as "
                f"{space[b][0]:g} s; give ranges (in spaces={{{kind!r}: ...}}) with {a}'s top <= {b}'s bottom.")
    return space


def _draw(space: Mapping[str, tuple[float, float]], n: int, method: str, seed: int) -> list[dict[str, float]]:
    """``n`` parameter sets from one design over ``space`` (log10 for LOG_PARAMS; fixed values kept)."""
    free = [k for k, (a, b) in space.items() if a < b]
    cols: dict[str, np.ndarray] = {}
    if free:
        ranges = {k: (np.log10(space[k]) if k in LOG_PARAMS else space[k]) for k in free}
        pts, _ = design({k: (float(a), float(b)) for k, (a, b) in ranges.items()}, n, method=method, seed=seed)
        for j, k in enumerate(free):
            col = 10.0 ** pts[:, j] if k in LOG_PARAMS else pts[:, j]
            cols[k] = np.clip(col, *space[k])
    return [{k: float(cols[k][i]) if k in cols else float(space[k][0]) for k in space} for i in range(n)]


def _int_seed(ss: np.random.SeedSequence) -> int:
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def campaign_signals(channels: Sequence[InputChannel], n_runs: int, duration: float, dt: float, *,
                     seed: int, design_method: str = "lhs",
                     spaces: Mapping[str, Mapping[str, Any]] | None = None) -> list[CampaignRun]:
    """The excitation side of a training campaign: ``n_runs`` runs of signals for every channel.

    Parameters
    ----------
    channels : sequence of InputChannel
        The model's external inputs (unique names), in the column order of ``inputs``.
    n_runs : int
        Number of runs, >= 1.
    duration, dt : float
        Length and interval of every run (s).
    seed : int
        Seed of every choice (kinds, designs, levels, noise), >= 0. The same seed gives
        bit-identical runs.
    design_method : {"lhs", "sobol", "halton", "random"}, default="lhs"
        Method of each kind's design (:func:`surrosim.sampling.design`).
    spaces : mapping or None, default=None
        Overrides of :func:`parameter_space`: ``{kind: {param: (lo, hi) or value}}``; a single
        value (or ``lo == hi``) fixes the parameter.

    Returns
    -------
    list of CampaignRun
        Run ``r`` has id ``f"run-{r:03d}"``.

    Notes
    -----
    Channel ``c`` with ``m`` kinds goes through them in cycles of ``m`` runs: every kind once
    a cycle, in the channel's order rotated by a random offset drawn per channel and cycle. So
    every kind is used equally often (within one) and kinds of different channels meet in
    changing combinations. All uses of one kind, over runs and channels, share one design of
    that many points over the kind's parameter space (frequencies over their log10), so the
    parameters fill their ranges. Seeds: ``runs, designs, kinds = SeedSequence(seed).spawn(3)``;
    run ``r``'s seed comes from ``runs.spawn(n_runs)[r]``, the design of kind ``GENERATOR_KINDS[j]``
    from ``designs.spawn(7)[j]`` (the first six as with ``spawn(6)``: adding ``constant`` changed no campaign), the rotations from ``kinds``.

    Raises
    ------
    ValidationError
        On bad channels, counts, times, seed, method or spaces.
    """
    who = "campaign_signals"
    if isinstance(channels, InputChannel) or not isinstance(channels, Sequence) or not channels:
        raise ValidationError(f"{who}: channels must be a non-empty sequence of InputChannel.")
    bad = [i for i, ch in enumerate(channels) if not isinstance(ch, InputChannel)]
    if bad:
        raise ValidationError(f"{who}: channels[{bad[0]}] is a {type(channels[bad[0]]).__name__}, expected an InputChannel.")
    names = [ch.name for ch in channels]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValidationError(f"{who}: channel names {dup} are repeated; each input needs its own name.")
    if isinstance(n_runs, bool) or not isinstance(n_runs, int | np.integer) or n_runs < 1:
        raise ValidationError(f"{who}: n_runs = {n_runs!r} must be an integer >= 1.")
    n_samples = _check_time(who, duration, dt)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValidationError(f"{who}: seed = {seed!r} must be an integer >= 0.")
    if design_method not in METHODS:
        hint = did_you_mean(design_method, METHODS) if isinstance(design_method, str) else ""
        raise ValidationError(f"{who}: design_method = {design_method!r} is not one of {list(METHODS)}{hint}")
    duration, dt, n_runs, seed = float(duration), float(dt), int(n_runs), int(seed)
    over = _check_spaces(spaces, duration, dt)

    ss_runs, ss_designs, ss_kinds = np.random.SeedSequence(seed).spawn(3)
    rot_rng = np.random.default_rng(ss_kinds)
    chosen: list[list[str]] = []       # chosen[c][r]
    for ch in channels:
        m = len(ch.kinds)
        shifts = rot_rng.integers(0, m, -(-n_runs // m))
        chosen.append([ch.kinds[(r % m + int(shifts[r // m])) % m] for r in range(n_runs)])

    drawn: dict[tuple[int, int], dict[str, float]] = {}
    for kind, ss in zip(GENERATOR_KINDS, ss_designs.spawn(len(GENERATOR_KINDS)), strict=True):
        uses = [(r, c) for r in range(n_runs) for c in range(len(channels)) if chosen[c][r] == kind]
        if not uses:
            continue
        space = _space(kind, duration, dt, over.get(kind, {}))
        sets = _draw(space, len(uses), design_method, _int_seed(ss))
        drawn.update(zip(uses, sets, strict=True))

    runs = []
    for r, ss in enumerate(ss_runs.spawn(n_runs)):
        run_seed = _int_seed(ss)
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(run_seed).spawn(len(channels))]
        inputs = np.empty((n_samples, len(channels)), dtype=np.float64)
        kinds, params = {}, {}
        for c, ch in enumerate(channels):
            kind, p = chosen[c][r], drawn[(r, c)]
            inputs[:, c] = signal(kind, p, duration, dt, ch, rngs[c])
            kinds[ch.name], params[ch.name] = kind, p
        runs.append(CampaignRun(id=f"run-{r:03d}", inputs=inputs, kinds=kinds, params=params,
                                seed=run_seed, names=tuple(names), dt=dt))
    return runs
