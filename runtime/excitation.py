"""Excitation signals for identifying the chair's 2x2 drive model (``chairpilot excite``).

An experiment drives both chair inputs (u1, u2) open loop with a designed signal and records
what the encoders measure; :mod:`chairpilot.design.identification.identifier` fits the model to the records. The signals
here are made for that fit and for the room the chair has:

* **both inputs excited, mutually uncorrelated** -- each input has its own random (seeded)
  content, and the two are combined so that their cross-correlation vanishes: over every block
  of four segments u1 follows the sign pattern (+, -, +, -) and u2 (+, -, -, +) (two orthogonal
  Walsh functions), so sum u1(k) u2(k) = 0 exactly, and nearly so at small lags; the
  multisine puts the two inputs on disjoint frequency lines, which makes them orthogonal at
  every lag over its period;
* **band 0.1-10 rad/s** (:data:`BAND`) -- a random binary signal (``prbs``) with a bit time of
  2.5 / omega_hi (its power is down 3 dB at 1.1 omega_hi), random steps (``steps``: levels of
  +-A and +-A/2 held 0.3-2 s, good for the static gains), or a multisine (``multisine``: lines
  from the lowest frequency the experiment allows, 2 pi / body length, to omega_hi);
* **amplitude within the chair's input range** -- every value is within +-``amplitude``, which
  the caller keeps within ``u_max``;
* **sign-alternating segments, so the chair stays near where it started** -- each segment is
  followed by its negative played backwards, so the chair drives back along the path it has
  just taken (exactly so for a chair without lag), and the integral of each input (the
  distance and the heading travelled, to first order) is zero after every pair of segments.
  Within a segment the running integral of each input is kept within
  :data:`INTEGRAL_BOUND_S` times its amplitude (a bit or step that would leave it changes
  sign), which bounds how far the chair gets before it comes back. The multisine is
  anti-periodic instead (u1 only on odd harmonics: u1(t + P/2) = -u1(t); u2 on the harmonics
  2 mod 4: u2(t + P/4) = -u2(t)), the same property. Segment lengths are drawn per block
  (3-6 s, then stretched together so that whole blocks fill the body) so that the spectral
  notches of the alternation do not pile up at fixed frequencies. The low-frequency end is where the room goes: a line at 0.1 rad/s of amplitude
  a moves the chair by about g(0) a / 0.1, so the multisine's lines below 1 rad/s are scaled
  down in proportion to their frequency.

Each signal starts with ``lead_s`` and ends with ``tail_s`` of zero input (the chair at rest,
then coming back to rest), and its body is made of whole blocks, so both integrals end at zero.
``u[k]`` is the input held over [k ts, (k+1) ts).

standard library + numpy only (the runner runs on the chair).

Example
-------
>>> x = excitation_signal("prbs", duration=30.0, ts=0.02, amplitude=(0.5, 0.5), seed=1)
>>> x.u.shape, float(abs(x.u).max()) <= 0.5
((1500, 2), True)
>>> abs(float(x.u[:, 0] @ x.u[:, 1])) < 1e-9          # uncorrelated at lag 0
True
>>> bool(abs(x.u.sum(axis=0)).max() < 1e-9)           # back where it started
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import ChairpilotError

__all__ = [
    "SIGNALS",
    "BAND",
    "ExcitationError",
    "Excitation",
    "excitation_signal",
    "band_power_fraction",
    "cross_correlation_peak",
    "integral_peak",
]

#: the signal kinds
SIGNALS = ("prbs", "multisine", "steps")
#: the frequency band the signals excite [rad/s]
BAND = (0.1, 10.0)
#: the longest experiment [s]
MAX_DURATION_S = 600.0
#: segment lengths are drawn from this range per block of four segments [s]
SEGMENT_S = (3.0, 6.0)
#: bit time of the random binary signal, times 1 / omega_hi [s rad/s]
BIT_FACTOR = 2.5
#: the running integral of each input stays within +- this times its amplitude [s]: times the
#: static gain, the distance (or heading) the chair moves away from where it started
INTEGRAL_BOUND_S = 1.2
#: hold times of the random steps [s]
STEP_HOLD_S = (0.3, 2.0)
#: the multisine's lines below this frequency are scaled by omega / MULTISINE_CORNER [rad/s]
MULTISINE_CORNER = 1.0
#: random phase sets tried for the multisine (the one with the lowest crest factor is kept)
MULTISINE_TRIES = 24

# sign patterns over a block of four segments: orthogonal, and each sums to zero pairwise
_WALSH_U1 = (1.0, -1.0, 1.0, -1.0)
_WALSH_U2 = (1.0, -1.0, -1.0, 1.0)


class ExcitationError(ChairpilotError, ValueError):
    """An excitation cannot be made as asked (the message names the option and value)."""


@dataclass(frozen=True, kw_only=True)
class Excitation:
    """A designed two-input excitation.

    Attributes
    ----------
    kind : one of :data:`SIGNALS`
    ts : sampling period [s]
    u : ndarray (n, 2), read-only
        the chair inputs; ``u[k]`` is held over [k ts, (k+1) ts) [input units]
    amplitude : (a1, a2)
        the bound of each input [input units]
    seed : int
        the seed the signal was drawn with (the same seed gives the same signal)
    lead_s, body_s : float
        zero input before the body, and the body's length [s]; the rest is zero input
    segments_s : tuple of float
        the lengths of the sign-alternating segments of the body [s]
    band : (lo, hi)
        the excited band [rad/s]
    """

    kind: str
    ts: float
    u: np.ndarray
    amplitude: tuple[float, float]
    seed: int
    lead_s: float
    body_s: float
    segments_s: tuple[float, ...]
    band: tuple[float, float]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.u.shape[0])

    @property
    def duration(self) -> float:
        """Length of the experiment [s]."""
        return self.n * self.ts

    def at(self, k: int) -> tuple[float, float]:
        """The inputs of sample ``k`` (zero outside the signal)."""
        if 0 <= k < self.n:
            return float(self.u[k, 0]), float(self.u[k, 1])
        return 0.0, 0.0


def _check(kind: str, duration: float, ts: float, amplitude: tuple[float, float],
           band: tuple[float, float], lead_s: float, tail_s: float) -> None:
    if kind not in SIGNALS:
        raise ExcitationError(f"--signal {kind!r}: unknown (expected one of "
                              f"{', '.join(SIGNALS)})")
    if not (math.isfinite(ts) and 0.0 < ts <= 1.0):
        raise ExcitationError(f"ts {ts!r} s: must be in (0, 1] s")
    for i, a in enumerate(amplitude):
        if not (math.isfinite(a) and a > 0.0):
            raise ExcitationError(f"--amplitude {a!r} (input {i + 1}): must be a positive "
                                  "number of input units")
    lo, hi = band
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ExcitationError(f"band {band!r} rad/s: must be 0 < lo < hi")
    if hi > math.pi / ts:
        raise ExcitationError(f"band upper end {hi:g} rad/s is beyond the Nyquist frequency "
                              f"{math.pi / ts:.3g} rad/s of ts = {ts:g} s")
    if not (lead_s >= 0.0 and tail_s >= 0.0):
        raise ExcitationError("lead and tail must be >= 0 s")
    shortest = lead_s + tail_s + 4 * SEGMENT_S[0]
    if not (math.isfinite(duration) and duration >= shortest):
        raise ExcitationError(f"--duration {duration!r} s: too short for one block of four "
                              f"sign-alternating segments (at least {shortest:g} s)")
    if duration > MAX_DURATION_S:
        raise ExcitationError(f"--duration {duration!r} s: an experiment lasts at most "
                              f"{MAX_DURATION_S:g} s (run more --repeats instead)")


def excitation_signal(kind: str, *, duration: float, ts: float,
                      amplitude: tuple[float, float], seed: int = 0,
                      band: tuple[float, float] = BAND, lead_s: float = 1.0,
                      tail_s: float = 3.0) -> Excitation:
    """Design an excitation of both chair inputs.

    Parameters
    ----------
    kind : "prbs", "multisine" or "steps"
    duration : length of the experiment [s] (lead, body and tail)
    ts : sampling period [s]
    amplitude : (a1, a2), the bound of each input [input units]
    seed : seed of the random content (the same seed gives the same signal)
    band : (lo, hi), the band to excite [rad/s]
    lead_s, tail_s : zero input before and after the body [s]

    Returns
    -------
    Excitation

    Raises
    ------
    ExcitationError
        an unknown kind, a non-positive amplitude, a band beyond the Nyquist frequency, or a
        duration too short for one block of segments.
    """
    amp = (float(amplitude[0]), float(amplitude[1]))
    band = (float(band[0]), float(band[1]))
    duration, ts = float(duration), float(ts)
    _check(kind, duration, ts, amp, band, lead_s, tail_s)
    n = int(round(duration / ts))
    n_lead = int(round(lead_s / ts))
    n_room = n - n_lead - int(round(tail_s / ts))
    rng = np.random.default_rng(int(seed))
    if kind == "multisine":
        body, segments = _multisine(rng, n_room - n_room % 4, ts, band)
    else:
        chunk = (_prbs_chunk(ts, band[1], INTEGRAL_BOUND_S) if kind == "prbs"
                 else _step_chunk(ts, INTEGRAL_BOUND_S))
        body, segments = _walsh_blocks(rng, n_room, ts, chunk)
    u = np.zeros((n, 2))
    u[n_lead:n_lead + body.shape[0]] = body * np.asarray(amp)
    u.setflags(write=False)
    return Excitation(kind=kind, ts=ts, u=u, amplitude=amp, seed=int(seed),
                      lead_s=n_lead * ts, body_s=body.shape[0] * ts,
                      segments_s=tuple(segments), band=band)


# --------------------------------------------------------------------------- the bodies

Chunk = Callable[[np.random.Generator, int], np.ndarray]


def _prbs_chunk(ts: float, w_hi: float, bound: float) -> Chunk:
    """A random binary signal +-1 with a bit time of BIT_FACTOR / w_hi (whole samples); a bit
    that would take the running integral beyond +-``bound`` [s] is flipped."""
    bit = max(1, int(round(BIT_FACTOR / w_hi / ts)))

    def chunk(rng: np.random.Generator, n: int) -> np.ndarray:
        bits = rng.choice((-1.0, 1.0), size=-(-n // bit))
        level = 0.0
        for i, b in enumerate(bits):
            if abs(level + b * bit * ts) > bound:
                bits[i] = b = -b
            level += b * bit * ts
        return np.repeat(bits, bit)[:n]
    return chunk


def _step_chunk(ts: float, bound: float) -> Chunk:
    """Random steps: levels +-1 and +-1/2, each held for a random time in STEP_HOLD_S; a step
    that would take the running integral beyond +-``bound`` [s] changes sign."""
    lo, hi = (max(1, int(round(h / ts))) for h in STEP_HOLD_S)

    def chunk(rng: np.random.Generator, n: int) -> np.ndarray:
        out = np.empty(n)
        k, last, level_s = 0, 0.0, 0.0
        while k < n:
            level = last
            while level == last:  # a step is a change of level
                level = float(rng.choice((-1.0, -0.5, 0.5, 1.0)))
            m = min(int(rng.integers(lo, hi + 1)), n - k)
            if abs(level_s + level * m * ts) > bound:
                # towards zero, and no further than the bound beyond it
                level = -math.copysign(abs(level), level_s) if level_s else level
                m = max(1, min(m, int((bound + abs(level_s)) / (abs(level) * ts))))
            out[k:k + m] = level
            k, last, level_s = k + m, level, level_s + level * m * ts
        return out
    return chunk


def _walsh_blocks(rng: np.random.Generator, n_room: int, ts: float, chunk: Chunk
                  ) -> tuple[np.ndarray, list[float]]:
    """Whole blocks of four segments: u1 = (s, -s~, s, -s~), u2 = (q, -q~, -q, q~), where x~ is
    x played backwards: every other segment drives the chair back along the path the one before
    took (exactly so for a chair without lag).

    The segment lengths are drawn from SEGMENT_S, one per block, and then stretched together
    so that the blocks fill the ``n_room`` samples (but for fewer than four); each block has
    fresh content s, q for each input.
    """
    lo, hi = (int(round(s / ts)) for s in SEGMENT_S)
    quarter = n_room // 4
    n_blocks = max(1, int(round(quarter / (0.5 * (lo + hi)))))
    drawn = rng.integers(lo, hi + 1, size=n_blocks).astype(float)
    lengths = np.floor(drawn * quarter / drawn.sum()).astype(int)
    lengths[-1] += quarter - int(lengths.sum())  # the rounding goes to the last block
    parts: list[np.ndarray] = []
    segments: list[float] = []
    for m in lengths:
        s, q = chunk(rng, int(m)), chunk(rng, int(m))
        for k, (w1, w2) in enumerate(zip(_WALSH_U1, _WALSH_U2)):
            a, b = (s, q) if k % 2 == 0 else (s[::-1], q[::-1])  # back along the same path
            parts.append(np.column_stack((w1 * a, w2 * b)))
            segments.append(int(m) * ts)
    return np.concatenate(parts), segments


def _multisine(rng: np.random.Generator, n: int, ts: float, band: tuple[float, float]
               ) -> tuple[np.ndarray, list[float]]:
    """u1 on the odd harmonics, u2 on the harmonics 2 mod 4 of 2 pi / (n ts), within ``band``.

    Lines below MULTISINE_CORNER have their amplitude scaled by omega / MULTISINE_CORNER; the
    phases are the random set (of MULTISINE_TRIES) with the lowest crest factor; each input is
    scaled to a peak of 1.
    """
    period = n * ts
    w0 = 2.0 * math.pi / period
    k = np.arange(1, int(band[1] / w0) + 1)
    w = k * w0
    in_band = w >= min(band[0], w0 * 1.0001)
    t = np.arange(n) * ts
    out = np.empty((n, 2))
    for col, keep in enumerate((k % 2 == 1, k % 4 == 2)):
        lines = w[keep & in_band]
        if lines.size == 0:
            raise ExcitationError(f"no multisine line of input {col + 1} within the band "
                                  f"{band[0]:g}-{band[1]:g} rad/s; use a longer --duration")
        amp = np.minimum(1.0, lines / MULTISINE_CORNER)
        best, best_crest = None, math.inf
        for _ in range(MULTISINE_TRIES):
            phase = rng.uniform(0.0, 2.0 * math.pi, size=lines.size)
            x = np.cos(np.outer(t, lines) + phase) @ amp
            crest = float(np.abs(x).max() / np.sqrt(np.mean(x * x)))
            if crest < best_crest:
                best, best_crest = x, crest
        assert best is not None
        out[:, col] = best / np.abs(best).max()
    return out, [period / 2.0, period / 2.0]


# --------------------------------------------------------------------------- analysis

def band_power_fraction(u: np.ndarray, ts: float, band: tuple[float, float] = BAND
                        ) -> np.ndarray:
    """Fraction of each column's power (mean removed) at frequencies within ``band``.

    Parameters
    ----------
    u : ndarray (n, m)
    ts : sampling period [s]
    band : (lo, hi) [rad/s]

    Returns
    -------
    ndarray (m,) in [0, 1]
    """
    u = np.asarray(u, dtype=float)
    x = u - u.mean(axis=0)
    p = np.abs(np.fft.rfft(x, axis=0)) ** 2
    w = 2.0 * math.pi * np.fft.rfftfreq(u.shape[0], ts)
    inside = (w >= band[0]) & (w <= band[1])
    total = p.sum(axis=0)
    return np.where(total > 0, p[inside].sum(axis=0) / np.where(total > 0, total, 1.0), 0.0)


def cross_correlation_peak(u: np.ndarray, max_lag: int) -> float:
    """Largest normalised cross-correlation of u[:, 0] and u[:, 1] over lags within
    +-``max_lag`` samples (0: uncorrelated, 1: one input a delayed copy of the other)."""
    a = np.asarray(u[:, 0], dtype=float)
    b = np.asarray(u[:, 1], dtype=float)
    scale = math.sqrt(float(a @ a) * float(b @ b))
    if scale == 0.0:
        return 0.0
    n = a.size
    peak = 0.0
    for lag in range(-max_lag, max_lag + 1):
        c = a[max(0, lag):n + min(0, lag)] @ b[max(0, -lag):n - max(0, lag)]
        peak = max(peak, abs(float(c)) / scale)
    return peak


def integral_peak(u: np.ndarray, ts: float) -> np.ndarray:
    """Largest magnitude of the running integral of each column [input units s]: times the
    static gain, about how far (m, rad) the chair moves away from where it started."""
    return np.abs(np.cumsum(np.asarray(u, dtype=float), axis=0) * ts).max(axis=0)
