"""
Identification of the dynamic model's th1..th6 from commands and measured velocities.

The model of :mod:`wmr_backstepping.core.model` is linear in its parameters::

    th1 u' - th3 w^2 + th4 u = u_ref(t - tau)
    th2 w' + th5 u w + th6 w = w_ref(t - tau)

with ``u, w`` the measured body velocities (``odom``), ``u_ref, w_ref`` the commands on
``cmd_vel`` and ``tau`` an unknown dead time. How it is solved:

1. **Grid.** A regular recording keeps its own instants (otherwise the velocities are
   interpolated linearly onto a uniform grid of the median period ``T``); each instant
   takes the last command stamped at or before it (commands are held).
2. **Filters.** No velocity is differenced. Every signal is first low-passed without
   phase at ``prefilter_cutoff`` (5 Hz: above the excitation band, the same filter on
   both sides of the equations, so they still hold), then goes through the state-variable
   filter ``F(s) = lambda^2 / (s + lambda)^2`` and ``s F(s)`` (its derivative),
   discretized exactly for ``T``: zero-order hold for the commands (they *are* held),
   first-order hold (linear between samples) for the measured signals. ``s F`` gives the
   filtered ``u', w'``. The products ``w^2, u w`` are formed from the low-passed
   velocities: the quantization noise of 5 ms encoder velocities (a 0.2 m/s quantum with
   600-pulse encoders) would otherwise add its variance to ``w^2``, a bias; the
   pre-filter also keeps that noise out of the ``u', w'`` regressors (errors in variables
   bias least squares).
3. **Dead time.** The filtered commands are delayed by ``tau`` (cubic Hermite
   interpolation of the smooth filtered signals, exact at whole samples); the dead time
   is the one of least normalized residual, searched over whole samples
   ``0 .. max_delay`` and refined to a fraction of a sample (golden section). Encoder
   velocities are mean velocities over the previous sample, so the dead time found is
   the command latency plus about ``T / 2``.
4. **Least squares** per equation on the first ``1 - validation_fraction`` of the record
   (after the filter's start transient), with standard errors ``sqrt(diag(s^2 (X^T
   X)^-1))``, ``s^2 = RSS / (n - 3)``. The filtered residuals are correlated over about
   ``1 / lambda``, so these standard errors are optimistic (5 to 10 times too small in
   simulation); Newey-West standard errors (Bartlett weights over ``CORRELATION_LENGTH /
   lambda``) are given too and came within a factor of 2 of the actual errors over noise
   realizations (the rest is bias from the encoder quantization). The condition number
   is that of the regressor matrix with unit-norm columns.
5. **Validation** on the held-out last part: the identified model, integrated with RK4
   from the recorded commands (held, delayed by the identified dead time) starting from
   the measured velocity, against the measured velocities. Raw encoder velocities at 5
   ms are dominated by quantization noise, so BOTH the measured and the simulated
   signals are low-passed without phase (Gaussian kernel, -3 dB at
   ``validation_cutoff``, 5 Hz by default: over three times the default excitation's
   1.5 Hz top and eight times the Pioneer's 0.6 Hz bandwidth, though below the
   Khepera's 7 Hz, where a 1.5 Hz excitation puts nothing) before ``fit = 100 (1 - |y -
   yhat| / |y - mean(y)|)`` per channel. Nothing else is done to them. In simulation the
   noise left after that low-pass alone caps the fit at about 96 to 97 %.

A recording that cannot give trustworthy parameters is refused with
:class:`IdentificationError`, whose message says what is wrong and what to change.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import scipy.ndimage
import scipy.signal

from wmr_backstepping.core.model import DynamicParameters

#: Parameter names in the order of ``theta``.
NAMES = ('th1', 'th2', 'th3', 'th4', 'th5', 'th6')

#: The filter's impulse response is cut where it has decayed below this (relative).
IMPULSE_TOLERANCE = 1e-15

#: A velocity whose local gain to the commands is below this fraction of the record's, over
#: its top or bottom share, is clipped.
CLIPPED_GAIN = 0.12

#: Stamps closer than this fraction of the sample period are the same instant.
STAMP_TOLERANCE = 0.01

#: Validation fit below which the result carries a warning note [%].
POOR_FIT = 80.0

#: Shortest time constant (th1 / th4, th2 / th6) a record resolves [sample periods]: a
#: shorter lag is indistinguishable from dead time, and an inertia near 0 would make the
#: controller's model singular, so it is held here (with a note).
INERTIA_FLOOR = 0.5

#: Residual correlation length for the Newey-West standard errors, in units of 1/lambda.
CORRELATION_LENGTH = 8.0

#: Golden-section iterations of the fractional dead time.
DELAY_ITERATIONS = 40


class IdentificationError(ValueError):
    """The recording cannot give trustworthy parameters; the message says what to change."""


@dataclass(frozen=True)
class IdentificationOptions:
    """
    How to identify.

    :param validation_fraction: held-out last part of the record for validation, 0..0.9
    :param max_delay: largest dead time searched [s]
    :param filter_bandwidth: lambda of the state-variable filter [rad/s]
    :param prefilter_cutoff: -3 dB frequency of the zero-phase low-pass of every signal
        before the state-variable filter (the products ``w^2, u w`` are formed from the
        low-passed velocities) [Hz]
    :param validation_cutoff: -3 dB frequency of the zero-phase low-pass applied to the
        measured and the simulated velocities before the fit [Hz]
    :param min_duration: shortest record accepted [s]
    :param min_excitation: smallest standard deviation of (u_ref [m/s], w_ref [rad/s])
        that counts as excitation
    :param saturation_fraction: largest fraction of the record a signal may sit at an
        extreme (clipped) before the record is refused
    :param max_condition: largest condition number of the (column-scaled) regressors
    """

    validation_fraction: float = 0.3
    max_delay: float = 0.1
    filter_bandwidth: float = 5.0
    prefilter_cutoff: float = 5.0
    validation_cutoff: float = 5.0
    min_duration: float = 20.0
    min_excitation: Tuple[float, float] = (1e-3, 1e-3)
    saturation_fraction: float = 0.2
    max_condition: float = 200.0

    def __post_init__(self) -> None:
        """Validate every field."""
        if not 0.0 < self.validation_fraction <= 0.9:
            raise ValueError('validation_fraction must be in (0, 0.9] (got {!r})'.format(
                self.validation_fraction))
        if not (math.isfinite(self.max_delay) and self.max_delay >= 0.0):
            raise ValueError('max_delay must be >= 0 s (got {!r})'.format(self.max_delay))
        for name in ('filter_bandwidth', 'prefilter_cutoff', 'validation_cutoff',
                     'min_duration', 'max_condition'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError('{} must be > 0 (got {!r})'.format(name, value))
        if not 0.0 < self.saturation_fraction < 1.0:
            raise ValueError('saturation_fraction must be in (0, 1) (got {!r})'.format(
                self.saturation_fraction))


@dataclass(frozen=True)
class Validation:
    """
    Measured and simulated velocities on the held-out part, both low-passed.

    :param t: time [s]
    :param u: measured linear velocity [m/s]
    :param u_sim: simulated linear velocity [m/s]
    :param w: measured angular velocity [rad/s]
    :param w_sim: simulated angular velocity [rad/s]
    :param cutoff: -3 dB frequency of the zero-phase low-pass of both [Hz]
    """

    t: np.ndarray
    u: np.ndarray
    u_sim: np.ndarray
    w: np.ndarray
    w_sim: np.ndarray
    cutoff: float


@dataclass(frozen=True)
class IdentificationResult:
    """
    Identified parameters and how good they are.

    :param theta: th1..th6
    :param std_errors: standard errors of th1..th6, ``s^2 (X^T X)^-1`` (optimistic: see
        the module)
    :param robust_errors: Newey-West standard errors of th1..th6 (residual correlation
        over ``CORRELATION_LENGTH / lambda`` taken into account)
    :param condition: condition numbers of the column-scaled regressors (u, w equation)
    :param dead_time: identified dead time [s]
    :param sample_period: grid period T [s]
    :param fit: validation fit per channel (u, w) [%]
    :param residual: normalized residual RSS / |y|^2 per equation (u, w)
    :param samples: samples used (identification, validation)
    :param filter_bandwidth: lambda of the state-variable filter [rad/s]
    :param validation: the held-out signals for a figure
    :param notes: remarks that do not refuse the record
    """

    theta: Tuple[float, ...]
    std_errors: Tuple[float, ...]
    robust_errors: Tuple[float, ...]
    condition: Tuple[float, float]
    dead_time: float
    sample_period: float
    fit: Tuple[float, float]
    residual: Tuple[float, float]
    samples: Tuple[int, int]
    filter_bandwidth: float
    validation: Validation
    notes: List[str] = field(default_factory=list)

    @property
    def dead_time_samples(self) -> float:
        """Return the dead time in sample periods."""
        return self.dead_time / self.sample_period

    def parameters(self) -> DynamicParameters:
        """
        Return the identified parameters as the model's type.

        :returns: th1..th6
        """
        return DynamicParameters.from_sequence(self.theta)


# -- filters ------------------------------------------------------------------------------

def svf_impulse_responses(bandwidth: float, period: float) -> Dict[str, np.ndarray]:
    """
    Return the discrete impulse responses of ``F = lambda^2/(s+lambda)^2`` and ``s F``.

    Exact discretizations for the sample period: ``'zoh'`` for a held input,
    ``'foh'`` for an input linear between samples. Each is an array (length, 2): column 0
    the response of ``F``, column 1 that of ``s F``, cut where it has decayed below
    :data:`IMPULSE_TOLERANCE`.

    :param bandwidth: lambda [rad/s]
    :param period: sample period [s]
    :returns: {'zoh': ..., 'foh': ...}
    """
    lam = bandwidth
    # States F u and s F u: x' = A x + B u, both observed.
    system = (np.array([[0.0, 1.0], [-lam * lam, -2.0 * lam]]), np.array([[0.0], [lam * lam]]),
              np.eye(2), np.zeros((2, 1)))
    x = lam * period
    length = 2
    while math.exp(-x * length) * (1.0 + x * length) * (1.0 + lam) > IMPULSE_TOLERANCE:
        length += 1
    impulse = np.zeros(length)
    impulse[0] = 1.0
    responses = {}
    for method in ('zoh', 'foh'):
        a, b, c, d, _ = scipy.signal.cont2discrete(system, period, method=method)
        numerators, denominator = scipy.signal.ss2tf(a, b, c, d)
        responses[method] = np.column_stack([scipy.signal.lfilter(numerator, denominator,
                                                                  impulse)
                                             for numerator in numerators])
    return responses


def _convolve(signal: np.ndarray, response: np.ndarray) -> np.ndarray:
    """Return the causal filter output (value, derivative) columns, zero initial state."""
    n = len(signal)
    return np.column_stack([scipy.signal.fftconvolve(signal, response[:, i])[:n]
                            for i in range(2)])


def lowpass(signal: np.ndarray, period: float, cutoff: float) -> np.ndarray:
    """
    Low-pass a signal without phase shift (Gaussian kernel, -3 dB at ``cutoff``).

    The ends are extended by mirroring (not the odd reflection of filtfilt, which pivots
    on the end sample and so doubles its noise), so a signal that does not start at zero
    shows no edge transient.

    :param signal: samples
    :param period: sample period [s]
    :param cutoff: -3 dB frequency [Hz]
    :returns: the filtered samples, same length
    """
    signal = np.asarray(signal, dtype=float)
    sigma = math.sqrt(math.log(2.0)) / (2.0 * math.pi * cutoff * period)  # [samples]
    half = int(math.ceil(4.0 * sigma))
    if half < 1 or len(signal) < 2:
        return signal.copy()
    # 'reflect' is numpy's 'symmetric' (d c b a | a b c d); the kernel spans +-half samples.
    return scipy.ndimage.gaussian_filter1d(signal, sigma, mode='reflect', truncate=half / sigma)


def delayed(filtered: np.ndarray, delay: float) -> np.ndarray:
    """
    Return a filtered signal delayed by a (fractional) number of samples.

    Cubic Hermite interpolation between samples from the filtered value and derivative
    (exact at whole samples); the samples before the start take the first value.

    :param filtered: (n, 2) columns value, derivative [per sample period, i.e. times T]
    :param delay: delay [samples], >= 0
    :returns: value at ``k - delay`` for each k
    """
    n = len(filtered)
    whole = int(math.floor(delay))
    fraction = delay - whole
    index = np.arange(n) - whole
    upper = np.clip(index, 0, n - 1)
    if fraction < 1e-12:
        return filtered[upper, 0]
    lower = np.clip(index - 1, 0, n - 1)
    s = 1.0 - fraction  # position from the lower sample, 0..1
    h00 = 2 * s ** 3 - 3 * s ** 2 + 1
    h10 = s ** 3 - 2 * s ** 2 + s
    h01 = -2 * s ** 3 + 3 * s ** 2
    h11 = s ** 3 - s ** 2
    return (h00 * filtered[lower, 0] + h10 * filtered[lower, 1] + h01 * filtered[upper, 0]
            + h11 * filtered[upper, 1])


# -- data checks --------------------------------------------------------------------------

def _array(name: str, values: Sequence[float]) -> np.ndarray:
    array = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(array)):
        raise IdentificationError('{} has non-finite values: remove or repair them'.format(
            name))
    return array


def resample(t_command: Sequence[float], u_ref: Sequence[float], w_ref: Sequence[float],
             t_measured: Sequence[float], u: Sequence[float], w: Sequence[float]
             ) -> Tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Put commands and measured velocities on one uniform grid.

    A regular recording (stamps within 1 % of a period of a uniform grid) keeps its own
    instants; otherwise the grid has the median period of the measurements and the
    velocities are interpolated linearly. The grid starts at the first measurement at or
    after the first command and each instant takes the last command stamped at or before
    it (held; stamps within 1 % of a period count as equal).

    :param t_command: command stamps [s], non-decreasing
    :param u_ref: linear commands [m/s]
    :param w_ref: angular commands [rad/s]
    :param t_measured: measurement stamps [s], increasing
    :param u: measured linear velocity [m/s]
    :param w: measured angular velocity [rad/s]
    :returns: (period [s], t, u_ref, w_ref, u, w) on the grid
    :raises IdentificationError: mismatched lengths, too few or unordered samples
    """
    tc, ur, wr = (_array(n, v) for n, v in (('cmd_vel stamps', t_command),
                                            ('u_ref', u_ref), ('w_ref', w_ref)))
    tm, um, wm = (_array(n, v) for n, v in (('odom stamps', t_measured), ('u', u),
                                            ('w', w)))
    if not len(tc) == len(ur) == len(wr) or not len(tm) == len(um) == len(wm):
        raise IdentificationError('commands and their stamps (or velocities and theirs) '
                                  'differ in length')
    if len(tc) < 10 or len(tm) < 10:
        raise IdentificationError('too short: {} commands and {} measurements; record at '
                                  'least 60 s of excitation'.format(len(tc), len(tm)))
    if np.any(np.diff(tc) < 0.0) or np.any(np.diff(tm) <= 0.0):
        raise IdentificationError('stamps must increase (commands: never decrease): sort '
                                  'the samples by time')
    tm, um, wm = (values[tm >= tc[0] - STAMP_TOLERANCE * (tm[1] - tm[0])]
                  for values in (tm, um, wm))
    if len(tm) < 10:
        raise IdentificationError('too short: fewer than 10 measurements after the first '
                                  'command; record at least 60 s of excitation')
    period = float(np.median(np.diff(tm)))
    uniform = (tm[-1] - tm[0]) / (len(tm) - 1)
    if np.max(np.abs(tm - tm[0] - uniform * np.arange(len(tm)))) < STAMP_TOLERANCE * period:
        period, t = uniform, tm  # a regular recording: its own instants, no interpolation
    else:
        t = tm[0] + period * np.arange(int(math.floor((tm[-1] - tm[0]) / period + 1e-6)) + 1)
    # A command answers the measurement stamped as it is; stamps may differ by rounding.
    held = np.searchsorted(tc, t + STAMP_TOLERANCE * period, side='right') - 1
    return (period, t, ur[held], wr[held], np.interp(t, tm, um), np.interp(t, tm, wm))


def _extremes(values: np.ndarray, tolerance: float) -> List[Tuple[str, float, np.ndarray]]:
    """Return ('maximum'/'minimum', value, mask of samples within tolerance of it)."""
    high, low = float(values.max()), float(values.min())
    return [('maximum', high, values >= high - tolerance),
            ('minimum', low, values <= low + tolerance)]


def check_record(period: float, u_ref: np.ndarray, w_ref: np.ndarray, u: np.ndarray,
                 w: np.ndarray, options: IdentificationOptions) -> None:
    """
    Refuse a record that is too short, not excited or saturated.

    :param period: sample period [s]
    :param u_ref: linear commands on the grid [m/s]
    :param w_ref: angular commands on the grid [rad/s]
    :param u: measured linear velocity on the grid [m/s]
    :param w: measured angular velocity on the grid [rad/s]
    :param options: thresholds
    :raises IdentificationError: what is wrong and what to change
    """
    duration = period * (len(u) - 1)
    if duration < options.min_duration:
        raise IdentificationError(
            'too short: the record covers {:.3g} s, identification needs at least {:g} s; '
            'record at least 60 s of excitation'.format(duration, options.min_duration))
    channels = (('u_ref', 'm/s', u_ref, 'u', u, 0), ('w_ref', 'rad/s', w_ref, 'w', w, 1))
    for name, unit, command, measured_name, measured, i in channels:
        spread = float(np.std(command))
        if spread < options.min_excitation[i]:
            raise IdentificationError(
                'no excitation on {}: the command is constant (std {:.3g} {} < {:g}); drive '
                'both channels with a varying signal (e.g. the excitation node with '
                'amplitude > 0 on each)'.format(name, spread, unit, options.min_excitation[i]))
    for name, unit, command, measured_name, measured, i in channels:
        span = float(command.max() - command.min())
        tolerance = 1e-6 * span + 1e-12
        _, counts = np.unique(np.round(command / tolerance), return_counts=True)
        two_level = float(np.sum(np.sort(counts)[-2:])) >= 0.8 * len(command)  # a PRBS
        for side, value, mask in _extremes(command, tolerance):
            stuck = float(np.mean(mask))
            if stuck > options.saturation_fraction and not two_level and abs(value) > 1e-9:
                raise IdentificationError(
                    'saturated: {} sits at its {} {:.4g} {} for {:.0f} % of the record; lower '
                    'the excitation (offset and amplitude) below the limit that clips '
                    'it'.format(name, side, value, unit, 100.0 * stuck))
        smooth = lowpass(measured, period, options.validation_cutoff)
        share = 100.0 * options.saturation_fraction
        edge_low, edge_high = np.percentile(smooth, [share, 100.0 - share])
        gain = _range(smooth) / max(_range(command), 1e-12)
        spread = float(np.std(command))
        for side, mask in (('maximum', smooth >= edge_high), ('minimum', smooth <= edge_low)):
            # Clipped: over the top (bottom) share of the velocities the commands still
            # spread but the velocity hardly follows them (a local gain far below the
            # record's); a held PRBS level or an idle robot's zero command does not spread.
            there = command[mask]
            deviation = _mad(there)
            if deviation > 0.1 * spread and \
                    _mad(smooth[mask]) < CLIPPED_GAIN * gain * deviation:
                raise IdentificationError(
                    'saturated: measured {} is flat at its {} {:.4g} {} (the {} {:.0f} % of '
                    'the record) while {} keeps varying there (an actuator or wheel-speed '
                    'limit); lower the excitation (offset and amplitude) until the robot '
                    'follows it'.format(
                        measured_name, side, float(np.median(smooth[mask])), unit,
                        'top' if side == 'maximum' else 'bottom', share, name))


def _range(values: np.ndarray) -> float:
    """Return the 5 % to 95 % percentile range (robust to a start-up transient)."""
    low, high = np.percentile(values, [5.0, 95.0])
    return float(high - low)


def _mad(values: np.ndarray) -> float:
    """Return the median absolute deviation from the median."""
    return float(np.median(np.abs(values - np.median(values)))) if len(values) else 0.0


# -- least squares ------------------------------------------------------------------------

@dataclass(frozen=True)
class _Fit:
    """Least squares of one equation."""

    theta: np.ndarray
    std_errors: np.ndarray
    robust_errors: np.ndarray
    condition: float
    residual: float


def _inertia_floored(regressors: np.ndarray, target: np.ndarray, lags: int,
                     floor: float) -> Tuple[_Fit, bool]:
    """
    Fit one equation, its inertia (first column) held at ``floor`` x its damping if below.

    :param regressors: columns (derivative, coupling, velocity)
    :param target: the filtered commands
    :param lags: Newey-West lags
    :param floor: smallest time constant inertia / damping [s]
    :returns: the fit, and whether the inertia was held at the floor
    """
    fit = least_squares(regressors, target, lags)
    if not fit.theta[0] < floor * fit.theta[2]:
        return fit, False
    inertia = floor * fit.theta[2]
    rest = least_squares(regressors[:, 1:], target - inertia * regressors[:, 0], lags)
    return _Fit(np.concatenate(([inertia], rest.theta)),
                np.concatenate(([fit.std_errors[0]], rest.std_errors)),
                np.concatenate(([fit.robust_errors[0]], rest.robust_errors)),
                rest.condition, rest.residual), True


def least_squares(regressors: np.ndarray, target: np.ndarray, lags: int = 0) -> _Fit:
    """
    Solve one equation by least squares.

    :param regressors: (n, p) matrix X
    :param target: (n,) vector y
    :param lags: correlation length of the residuals [samples] for the Newey-West
        standard errors (Bartlett weights); 0 = white residuals
    :returns: theta, standard errors sqrt(diag(s^2 (X^T X)^-1)) and their Newey-West
        counterparts, the condition number of X with unit-norm columns and the normalized
        residual RSS / |y|^2
    """
    norms = np.sqrt(np.sum(regressors * regressors, axis=0))
    norms[norms == 0.0] = 1.0
    scaled = regressors / norms
    solution, _, _, singular = np.linalg.lstsq(scaled, target, rcond=None)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0.0 else math.inf
    theta = solution / norms
    residual = target - regressors @ theta
    rss = float(np.sum(residual * residual))
    n, p = regressors.shape
    variance = rss / max(n - p, 1)
    try:
        inverse = np.linalg.inv(scaled.T @ scaled)
    except np.linalg.LinAlgError:
        infinite = np.full(p, math.inf)
        return _Fit(theta, infinite, infinite, condition, math.inf)
    covariance = variance * inverse / np.outer(norms, norms)
    std_errors = np.sqrt(np.abs(np.diag(covariance)))
    # Newey-West: the scores x_t e_t are correlated over the filter's memory, so their
    # covariance sums the lagged ones with Bartlett weights.
    scores = scaled * residual[:, None]
    lag = np.arange(min(lags, n - 1) + 1)
    weights = np.where(lag == 0, 1.0, 2.0) * (1.0 - lag / (lags + 1.0))
    middle = np.zeros((p, p))
    for i in range(p):
        for j in range(i, p):
            # correlation[n - 1 + l] = sum_t s_i[t + l] s_j[t]
            correlation = scipy.signal.correlate(scores[:, i], scores[:, j], method='fft')
            ahead, behind = correlation[n - 1 + lag], correlation[n - 1 - lag]
            middle[i, j] = middle[j, i] = 0.5 * float(np.sum(weights * (ahead + behind)))
    robust = inverse @ middle @ inverse / np.outer(norms, norms)
    robust_errors = np.sqrt(np.abs(np.diag(robust)))
    return _Fit(theta, std_errors, robust_errors, condition,
                rss / max(float(np.sum(target * target)), 1e-300))


# -- simulation ---------------------------------------------------------------------------

def simulate_velocities(theta: Sequence[float], period: float, u_ref: np.ndarray,
                        w_ref: np.ndarray, dead_time: float, start: int,
                        initial: Tuple[float, float]) -> Tuple[np.ndarray, np.ndarray]:
    """
    Integrate the velocity model from held, delayed commands (RK4).

    Over each period ``[t_k, t_k+1)`` the command acting is the one held at
    ``t - dead_time``: with ``dead_time = (D + f) T``, command ``k - D - 1`` for the
    first ``f T`` and command ``k - D`` for the rest (before the record's first command:
    the first). Each part is integrated in steps of at most a quarter period, each exact
    for one equation with the other velocity held (an exponential integrator): the linear
    lags exactly, whatever their time constants (wheel speed loops far faster than the
    period cost no more steps), the small coupling terms th3 w^2 and th5 u w to first
    order in the step.

    :param theta: th1..th6
    :param period: sample period T [s]
    :param u_ref: linear commands on the grid [m/s]
    :param w_ref: angular commands on the grid [rad/s]
    :param dead_time: [s], >= 0
    :param start: grid index where the simulation starts
    :param initial: (u, w) at ``start`` [m/s, rad/s]
    :returns: simulated (u, w) at the grid instants from ``start`` on; inf once diverged
    """
    th1, th2, th3, th4, th5, th6 = (float(v) for v in theta)
    delay = dead_time / period
    whole = int(math.floor(delay + 1e-12))
    fraction = max(0.0, delay - whole)
    n = len(u_ref)
    parts = []
    for length in (fraction * period, (1.0 - fraction) * period):
        steps = int(math.ceil(length / (0.25 * period) - 1e-9)) if length > 1e-15 else 0
        parts.append((steps, length / steps if steps else 0.0))
    u, w = initial
    out_u = np.full(n - start, math.inf)
    out_w = np.full(n - start, math.inf)
    for k in range(start, n):
        out_u[k - start], out_w[k - start] = u, w
        for (steps, h), index in zip(parts, (k - whole - 1, k - whole)):
            j = min(max(index, 0), n - 1)
            cu, cw = float(u_ref[j]), float(w_ref[j])
            for _ in range(steps):
                u_next = _relax(u, th1, th4, cu + th3 * w * w, h)
                w = _relax(w, th2, th5 * u + th6, cw, h)
                u = u_next
        if not (abs(u) < 1e6 and abs(w) < 1e6):
            break
    return out_u, out_w


def _relax(x: float, inertia: float, damping: float, forcing: float, h: float) -> float:
    """Return x after ``h`` of ``inertia x' = forcing - damping x`` (exact, constants)."""
    rate = damping * h / inertia
    if abs(rate) < 1e-9:
        return x + h * (forcing - damping * x) / inertia
    if rate < -700.0:  # growing beyond the floats: diverged
        return math.inf
    steady = forcing / damping
    return steady + (x - steady) * math.exp(-rate)


def fit_percent(measured: np.ndarray, simulated: np.ndarray) -> float:
    """
    Return the fit ``100 (1 - |y - yhat| / |y - mean(y)|)`` [%].

    :param measured: y
    :param simulated: yhat
    :returns: the fit; 100 is perfect, it is unbounded below (-inf once diverged)
    """
    if not np.all(np.isfinite(simulated)):
        return -math.inf
    spread = math.sqrt(float(np.sum((measured - measured.mean()) ** 2)))
    if spread == 0.0:
        return -math.inf
    return 100.0 * (1.0 - math.sqrt(float(np.sum((measured - simulated) ** 2))) / spread)


# -- identification -----------------------------------------------------------------------

def identify(t_command: Sequence[float], u_ref: Sequence[float], w_ref: Sequence[float],
             t_measured: Sequence[float], u: Sequence[float], w: Sequence[float],
             options: Optional[IdentificationOptions] = None) -> IdentificationResult:
    """
    Identify th1..th6 and the dead time from a recording (see the module for how).

    :param t_command: command stamps [s] (``cmd_vel``, each stamped with the instant it
        answers)
    :param u_ref: linear commands [m/s]
    :param w_ref: angular commands [rad/s]
    :param t_measured: measurement stamps [s] (``odom``)
    :param u: measured linear velocity [m/s]
    :param w: measured angular velocity [rad/s]
    :param options: how to identify (defaults when None)
    :returns: the parameters, their standard errors, condition numbers, dead time,
        validation fit and signals
    :raises IdentificationError: the record is too short, not excited, saturated or
        ill-conditioned, or gives a physically impossible model
    """
    options = options or IdentificationOptions()
    period, t, cu, cw, mu, mw = resample(t_command, u_ref, w_ref, t_measured, u, w)
    check_record(period, cu, cw, mu, mw, options)
    n = len(t)
    max_shift = options.max_delay / period  # [samples]
    lam = min(options.filter_bandwidth, 0.5 / period)
    responses = svf_impulse_responses(lam, period)
    # The same zero-phase low-pass on every signal; the products from low-passed
    # velocities, so that the noise variance does not enter w^2.
    su, sw, pu, pw = (lowpass(x, period, options.prefilter_cutoff) for x in (mu, mw, cu, cw))
    f_u, f_w = _convolve(su, responses['foh']), _convolve(sw, responses['foh'])
    f_ww = _convolve(lowpass(sw * sw, period, options.prefilter_cutoff), responses['foh'])
    f_uw = _convolve(lowpass(su * sw, period, options.prefilter_cutoff), responses['foh'])
    f_cu, f_cw = _convolve(pu, responses['zoh']), _convolve(pw, responses['zoh'])
    # Derivative columns in units of one sample period for the Hermite interpolation.
    f_cu[:, 1] *= period
    f_cw[:, 1] *= period
    begin = int(math.ceil(12.0 / (lam * period))) + int(math.ceil(max_shift)) + 2
    split = int(round(n * (1.0 - options.validation_fraction)))
    if split - begin < 100 or n - split < 100:
        raise IdentificationError(
            'too short: {} samples for identification and {} for validation (at least 100 '
            'each); record longer or lower the sample period'.format(
                max(split - begin, 0), n - split))
    part = slice(begin, split)
    x_u = np.column_stack([f_u[part, 1], -f_ww[part, 0], f_u[part, 0]])
    x_w = np.column_stack([f_w[part, 1], f_uw[part, 0], f_w[part, 0]])
    grams = [(x, x.T @ x) for x in (x_u, x_w)]

    def cost(delay: float) -> float:
        """
        Sum over the equations of RSS / |y|^2 with the commands delayed [samples].

        A delay whose least squares give a non-positive inertia or damping term (th1, th4;
        th2, th6) costs inf: where a short lag and a dead time are hard to tell apart (a
        robot with fast wheel speed loops), the longest delay would otherwise win with a
        slightly negative th1, the lag taken for a lead.
        """
        total = 0.0
        for (x, gram), filtered in zip(grams, (f_cu, f_cw)):
            y = delayed(filtered, delay)[part]
            xty = x.T @ y
            yty = float(np.sum(y * y))
            theta = np.linalg.lstsq(gram, xty, rcond=None)[0]
            if not (theta[0] > 0.0 and theta[2] > 0.0):
                return math.inf
            total += max(yty - float(theta @ xty), 0.0) / max(yty, 1e-300)
        return total

    costs = [cost(float(d)) for d in range(int(math.floor(max_shift)) + 1)]
    best = int(np.argmin(costs))
    low, high = max(0.0, best - 1.0), min(max_shift, best + 1.0)
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = high - ratio * (high - low), low + ratio * (high - low)
    cost_a, cost_b = cost(a), cost(b)
    for _ in range(DELAY_ITERATIONS if high > low else 0):
        if cost_a < cost_b:
            high, b, cost_b = b, a, cost_a
            a = high - ratio * (high - low)
            cost_a = cost(a)
        else:
            low, a, cost_a = a, b, cost_b
            b = low + ratio * (high - low)
            cost_b = cost(b)
    candidates = [(costs[best], float(best)), (min(cost_a, cost_b), a if cost_a < cost_b else b)]
    delay = min(candidates)[1]
    lags = int(math.ceil(CORRELATION_LENGTH / (lam * period)))
    floor = INERTIA_FLOOR * period
    fit_u, floored_u = _inertia_floored(x_u, delayed(f_cu, delay)[part], lags, floor)
    fit_w, floored_w = _inertia_floored(x_w, delayed(f_cw, delay)[part], lags, floor)
    for name, fit, signals in (('u', fit_u, 'u and w (the w^2 term)'),
                               ('w', fit_w, 'u and w (the u w term)')):
        if not fit.condition <= options.max_condition:
            raise IdentificationError(
                'ill-conditioned: the regressors of the {} equation are nearly collinear '
                '(condition number {:.3g} > {:g}); excite {} independently, over a wider '
                'band, e.g. the multisine excitation with a nonzero linear offset'.format(
                    name, fit.condition, options.max_condition, signals))
    th1, th3, th4 = fit_u.theta
    th2, th5, th6 = fit_w.theta
    theta = (float(th1), float(th2), float(th3), float(th4), float(th5), float(th6))
    order = ((fit_u, 0), (fit_w, 0), (fit_u, 1), (fit_u, 2), (fit_w, 1), (fit_w, 2))
    errors = tuple(float(fit.std_errors[i]) for fit, i in order)
    robust = tuple(float(fit.robust_errors[i]) for fit, i in order)
    for name, value in zip(NAMES, theta):
        if name in ('th1', 'th2', 'th4', 'th6') and not value > 0.0:
            raise IdentificationError(
                'identified {} = {:.4g} is not > 0 (no physical robot): check that cmd_vel '
                'and odom belong to the same robot and run, that the robot moved freely, '
                'and raise max_delay if its latency is longer than {:g} s'.format(
                    name, value, options.max_delay))
    dead_time = delay * period
    cutoff = min(options.validation_cutoff, 0.4 / period)
    smooth_u = lowpass(mu, period, cutoff)
    smooth_w = lowpass(mw, period, cutoff)
    sim_u, sim_w = simulate_velocities(theta, period, cu, cw, dead_time, split,
                                       (float(smooth_u[split]), float(smooth_w[split])))
    held_out = slice(split, n)
    if np.all(np.isfinite(sim_u)) and np.all(np.isfinite(sim_w)):
        sim_u, sim_w = lowpass(sim_u, period, cutoff), lowpass(sim_w, period, cutoff)
    validation = Validation(t[held_out], smooth_u[held_out], sim_u, smooth_w[held_out],
                            sim_w, cutoff)
    fits = (fit_percent(validation.u, sim_u), fit_percent(validation.w, sim_w))
    notes = []
    for name, fit in zip(('u', 'w'), fits):
        if not fit >= POOR_FIT:
            notes.append('the model explains the held-out {} poorly (fit {:.1f} %): look for '
                         'saturation, slip, a load or a dead zone the model lacks, or a '
                         'record that mixes runs'.format(name, fit))
    for name, floored, gain in (('th1', floored_u, 'th4'), ('th2', floored_w, 'th6')):
        if floored:
            notes.append('{} held at its floor {:.4g} (time constant {} / {} of {:g} sample '
                         'period): the lag is shorter than the record resolves and the dead '
                         'time carries it; excite a wider band or sample faster to resolve '
                         'it'.format(name, theta[NAMES.index(name)], name, gain,
                                     INERTIA_FLOOR))
    if delay >= max_shift - 1e-6 and max_shift > 0.0:
        notes.append('the dead time found is the largest searched ({:g} s): raise '
                     'max_delay'.format(options.max_delay))
    return IdentificationResult(
        theta=theta, std_errors=errors, robust_errors=robust,
        condition=(fit_u.condition, fit_w.condition), dead_time=dead_time,
        sample_period=period, fit=fits, residual=(fit_u.residual, fit_w.residual),
        samples=(split - begin, n - split), filter_bandwidth=lam, validation=validation,
        notes=notes)


# -- output -------------------------------------------------------------------------------

def yaml_float(value: float) -> str:
    """
    Format a number so every YAML 1.1 reader (PyYAML, rcl) reads a float.

    :param value: the number
    :returns: 9 significant digits, e.g. ``0.2604``, ``-0.000499``; ``1e-05`` becomes
        ``1.0e-05`` (PyYAML reads an exponent without a dot as a string)
    """
    text = '{:.9g}'.format(float(value))
    mantissa, _, exponent = text.partition('e')
    if '.' not in mantissa:
        mantissa += '.0'
    if exponent:
        sign = exponent[0] if exponent[0] in '+-' else '+'
        exponent = 'e' + sign + exponent.lstrip('+-')
    return mantissa + exponent


def render_parameter_file(result: IdentificationResult, source: str = '') -> str:
    """
    Render the parameter file the dynamic controller loads as it is.

    :param result: the identification
    :param source: where the data came from (the bag), for the comment header
    :returns: YAML text: ``/**/dynamic_controller: ros__parameters: robot: custom, theta``
    """
    lines = ['# Identified dynamic model (wmr_backstepping identify)']
    if source:
        lines.append('# source: {}'.format(source))
    lines.append('# dead time {:.4g} s ({:.2f} samples of {:g} s); validation fit u {:.1f} %, '
                 'w {:.1f} % (held-out {:d} samples, both low-passed at {:g} Hz)'.format(
                     result.dead_time, result.dead_time_samples, result.sample_period,
                     result.fit[0], result.fit[1], result.samples[1],
                     result.validation.cutoff))
    lines.append('# condition numbers u {:.3g}, w {:.3g}'.format(*result.condition))
    lines.append('# standard errors s^2 (X^T X)^-1 (optimistic): ' + ', '.join(
        '{} {:.2g}'.format(name, error) for name, error in zip(NAMES, result.std_errors)))
    lines.append('# standard errors Newey-West: ' + ', '.join(
        '{} {:.2g}'.format(name, error) for name, error in zip(NAMES, result.robust_errors)))
    lines += ['/**/dynamic_controller:', '  ros__parameters:', '    robot: custom',
              '    theta: [{}]'.format(', '.join(yaml_float(v) for v in result.theta))]
    return '\n'.join(lines) + '\n'
