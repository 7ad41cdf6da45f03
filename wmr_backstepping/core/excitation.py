"""
Open-loop excitation signals for identifying the robot's dynamic model.

The model (:mod:`wmr_backstepping.core.model`) is linear in th1..th6 with the regressors
u', w^2, u (linear channel) and w', u w, w (angular channel). To tell them apart the
commands must be rich in frequency and the two channels must vary independently:

- ``multisine``: a sum of cosines of equal amplitude and random phases (from the seed),
  normalized so that the peak deviation equals the configured amplitude. The linear
  channel uses the odd multiples of ``f0 = f_min / 2`` in the band, the angular channel the
  even ones, so the two are orthogonal over ``1 / f0``; then ``w^2`` (even multiples only,
  with ``w0 = 0``) is orthogonal to ``u`` and the part of ``u w`` that is not ``u0 w``
  (odd multiples) is orthogonal to ``w``: the regressors are not collinear.
- ``prbs``: a maximum-length binary sequence (+-amplitude around the offset) clocked at
  ``1 / (3 f_max)``, long enough to cover ``1 / f_min``; the angular channel uses the same
  sequence shifted by half its period (cross-correlation -1/N). With ``w0 = 0`` the
  ``w^2`` regressor is then constant, so th3 is only weakly identifiable: prefer the
  multisine.

Both fade in and out over ``ramp_time`` (raised cosine on the whole command, offset
included) so the robot starts and ends at rest, and are zero outside ``[0, duration]``.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import numpy as np

from wmr_backstepping.core.model import require_finite, require_positive

#: Allowed signal kinds.
SIGNALS = ('multisine', 'prbs')

#: Samples per period of the highest frequency on the grid the peak is measured on.
PEAK_SAMPLES_PER_PERIOD = 200

#: Samples per period of the highest frequency on which a multisine is normalized.
NORMALIZATION_SAMPLES_PER_PERIOD = 1000

#: Instants evaluated at once when measuring peaks (bounds the memory used).
CHUNK = 20000

#: Most spectral lines a multisine channel may have.
MAX_LINES = 5000


@dataclass(frozen=True)
class ExcitationConfig:
    """
    What excitation to send (defaults fit a Pioneer-like robot, time constants ~0.25 s).

    :param signal: 'multisine' or 'prbs'
    :param offset: mean command (u0 [m/s], w0 [rad/s])
    :param amplitude: peak deviation from the offset per channel (u [m/s], w [rad/s]), >= 0
    :param band: (f_min, f_max) [Hz] of the excited frequencies, 0 < f_min < f_max
    :param duration: length of the run [s]
    :param seed: seed of the random phases (multisine) or of the sequence's start (prbs)
    :param ramp_time: fade in at the start and fade out at the end [s], >= 0
    """

    signal: str = 'multisine'
    offset: Tuple[float, float] = (0.3, 0.0)
    amplitude: Tuple[float, float] = (0.2, 0.8)
    band: Tuple[float, float] = (0.05, 1.5)
    duration: float = 120.0
    seed: int = 0
    ramp_time: float = 2.0

    def __post_init__(self) -> None:
        """Validate every field."""
        if self.signal not in SIGNALS:
            raise ValueError('signal must be one of {} (got {!r})'.format(
                ', '.join(SIGNALS), self.signal))
        for name in ('offset', 'amplitude', 'band'):
            value = tuple(getattr(self, name))
            if len(value) != 2:
                raise ValueError('{} must have 2 elements (got {!r})'.format(name, value))
            object.__setattr__(self, name, tuple(
                require_finite('{}[{}]'.format(name, i), v) for i, v in enumerate(value)))
        if min(self.amplitude) < 0.0:
            raise ValueError('amplitude must be >= 0 per channel (got {!r})'.format(
                self.amplitude))
        f_min, f_max = self.band
        require_positive('band[0] (f_min)', f_min, 'Hz')
        if f_max <= f_min:
            raise ValueError('band must be (f_min, f_max) with f_max > f_min (got {!r})'.format(
                self.band))
        lines = int((f_max - f_min) / f_min) + 2
        if self.signal == 'multisine' and lines > MAX_LINES:
            raise ValueError('band {!r} Hz gives about {} spectral lines per channel (at most '
                             '{}): raise f_min'.format(self.band, lines, MAX_LINES))
        require_positive('duration', self.duration, 's')
        ramp = require_finite('ramp_time', self.ramp_time)
        if ramp < 0.0 or 2.0 * ramp >= self.duration:
            raise ValueError('ramp_time must be >= 0 s and less than half the duration {:g} s '
                             '(got {!r})'.format(self.duration, self.ramp_time))
        object.__setattr__(self, 'ramp_time', ramp)
        object.__setattr__(self, 'duration', float(self.duration))
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError('seed must be an integer >= 0 (got {!r})'.format(self.seed))


def _mls(bits: int) -> np.ndarray:
    """
    Return one period of a maximum-length sequence as +-1 (Fibonacci LFSR).

    :param bits: register length, 3..20
    :returns: 2**bits - 1 values
    """
    # Taps (1-based) of primitive polynomials, from the usual tables.
    taps = {3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
            9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
            14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14),
            18: (18, 11), 19: (19, 6, 2, 1), 20: (20, 17)}[bits]
    state = [1] * bits
    out = np.empty(2 ** bits - 1)
    for i in range(len(out)):
        out[i] = 1.0 if state[-1] else -1.0
        feedback = 0
        for tap in taps:
            feedback ^= state[tap - 1]
        state = [feedback] + state[:-1]
    return out


class Excitation:
    """
    The excitation signal of a configuration, as a function of time.

    :param config: what to send
    """

    def __init__(self, config: ExcitationConfig) -> None:
        self.config = config
        f_min, f_max = config.band
        rng = np.random.default_rng(config.seed)
        if config.signal == 'multisine':
            f0 = 0.5 * f_min
            first = int(math.ceil(f_min / f0 - 1e-9))
            last = int(math.floor(f_max / f0 + 1e-9))
            harmonics = np.arange(first, last + 1)
            self._frequencies = (f0 * harmonics[harmonics % 2 == 1],  # u: odd multiples
                                 f0 * harmonics[harmonics % 2 == 0])  # w: even multiples
            self._phases = tuple(rng.uniform(0.0, 2.0 * math.pi, len(f))
                                 for f in self._frequencies)
            period = 1.0 / f0
            grid = np.arange(0.0, period, 1.0 / (NORMALIZATION_SAMPLES_PER_PERIOD * f_max))
            self._scale = []
            for frequencies, phases in zip(self._frequencies, self._phases):
                peak = max((float(np.max(np.abs(self._sum(frequencies, phases, chunk))))
                            for chunk in np.array_split(grid, len(grid) // CHUNK + 1)),
                           default=0.0)
                self._scale.append(1.0 / peak if peak > 0.0 else 0.0)
        else:
            self._clock = 1.0 / (3.0 * f_max)
            bits = max(3, int(math.ceil(math.log2(1.0 / (f_min * self._clock) + 1.0))))
            if bits > 20:
                raise ValueError('band {!r} Hz needs a PRBS of more than 20 bits: raise '
                                 'f_min'.format(config.band))
            sequence = _mls(bits)
            start = int(rng.integers(len(sequence)))
            sequence = np.roll(sequence, -start)
            self._sequences = (sequence, np.roll(sequence, -(len(sequence) // 2)))
        grid = np.linspace(0.0, config.duration,
                           int(config.duration * PEAK_SAMPLES_PER_PERIOD * f_max) + 2)
        peak = [0.0, 0.0]
        for chunk in np.array_split(grid, len(grid) // CHUNK + 1):
            for i, values in enumerate(self.commands(chunk)):
                peak[i] = max(peak[i], float(np.max(np.abs(values))))
        self._peak = (peak[0], peak[1])

    @staticmethod
    def _sum(frequencies: np.ndarray, phases: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Return the sum of unit cosines at times ``t`` [s]."""
        if len(frequencies) == 0:
            return np.zeros_like(t)
        return np.cos(2.0 * math.pi * np.outer(t, frequencies) + phases).sum(axis=1)

    def _deviation(self, channel: int, t: np.ndarray) -> np.ndarray:
        """Return the unit-peak deviation of one channel at times ``t`` [s]."""
        if self.config.signal == 'multisine':
            return self._scale[channel] * self._sum(
                self._frequencies[channel], self._phases[channel], t)
        sequence = self._sequences[channel]
        index = np.floor(t / self._clock).astype(int) % len(sequence)
        return sequence[index]

    def _envelope(self, t: np.ndarray) -> np.ndarray:
        """Return the fade (0..1, raised cosine) at times ``t`` [s], 0 outside the run."""
        config = self.config
        inside = (t >= 0.0) & (t <= config.duration)
        if config.ramp_time <= 0.0:
            return inside.astype(float)
        edge = np.clip(np.minimum(t, config.duration - t) / config.ramp_time, 0.0, 1.0)
        return np.where(inside, 0.5 - 0.5 * np.cos(math.pi * edge), 0.0)

    def commands(self, t: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return the commands at many instants.

        :param t: times since the start of the run [s]
        :returns: (u_ref [m/s], w_ref [rad/s]) arrays, zero outside ``[0, duration]``
        """
        t = np.asarray(t, dtype=float)
        envelope = self._envelope(t)
        offset, amplitude = self.config.offset, self.config.amplitude
        return tuple(envelope * (offset[i] + amplitude[i] * self._deviation(i, t))
                     for i in range(2))

    def command(self, t: float) -> Tuple[float, float]:
        """
        Return the command at one instant.

        :param t: time since the start of the run [s]
        :returns: (u_ref [m/s], w_ref [rad/s]); (0, 0) before 0 and after ``duration``
        """
        if not 0.0 <= t <= self.config.duration:
            return 0.0, 0.0
        u, w = self.commands(np.array([t]))
        return float(u[0]) + 0.0, float(w[0]) + 0.0  # + 0.0: no -0.0

    def peak(self) -> Tuple[float, float]:
        """
        Return the largest command magnitudes over the run.

        Measured on a grid of :data:`PEAK_SAMPLES_PER_PERIOD` points per period of
        ``f_max`` (the continuous peak of a multisine is at most ~1e-4 relative above it).

        :returns: (max |u_ref| [m/s], max |w_ref| [rad/s])
        """
        return self._peak


def check_limits(config: ExcitationConfig, max_linear: float, max_angular: float) -> None:
    """
    Refuse an excitation whose peak command exceeds the robot's limits.

    :param config: the excitation
    :param max_linear: limit on |u_ref| [m/s]; 0 = no limit
    :param max_angular: limit on |w_ref| [rad/s]; 0 = no limit
    :raises ValueError: one line naming the peak, the limit and what to lower
    """
    peak = Excitation(config).peak()
    channels = (('u_ref', 'm/s', 'max_linear', max_linear, 0),
                ('w_ref', 'rad/s', 'max_angular', max_angular, 1))
    for name, unit, limit_name, limit, i in channels:
        limit = require_finite(limit_name, limit)
        if limit < 0.0:
            raise ValueError('{} must be >= 0 {} (0 = no limit; got {!r})'.format(
                limit_name, unit, limit))
        if limit > 0.0 and peak[i] > limit:
            raise ValueError(
                'excitation peak |{}| {:.4g} {} exceeds {} {:.4g} {}: lower |offset[{}]| + '
                'amplitude[{}] (now {:g} + {:g}) by at least {:.3g} {}'.format(
                    name, peak[i], unit, limit_name, limit, unit, i, i,
                    abs(config.offset[i]), config.amplitude[i], peak[i] - limit, unit))
