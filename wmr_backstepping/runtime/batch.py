"""
Batch simulator: many draws of one scenario stepped at once, each run as ``simulate`` runs it.

A draw is what a robustness sweep varies: the model the velocity loop believes (th1..th6)
and the plant's noise seed. Everything else is the scenario's and the same for every draw:
the instants, the reference of each instant, the load of each integration substep, when each
command becomes due, the velocity stage's sample times and restarts. :class:`Schedule`
takes those once, from the very pieces the pure simulator runs (the plant's substeps and
command queue, the position stage's reference buffer, the velocity stage's timing, the
disturbance), and :func:`simulate_batch` then steps every draw through them with the
arithmetic kernels (:mod:`wmr_backstepping.core.kernel`) compiled by numba: the plant's RK4
and wheels, the encoders' quantization and odometry, the velocity noise drawn from each
draw's generator as the plant draws it, the command latency, clamp and brake, the position
law and every mode's velocity law. The loop that calls them (:func:`_run_draws`) is
``simulate``'s loop written for the compiler: the order of the steps within an instant, the
due commands taken at each substep, the brake, the encoders' first reading. The arithmetic
in it is the kernels', so a draw's run equals ``simulate``'s of the same draw to the bit
(tested on draws of every mode, noise on, which also holds the two loops together).

What it does not take: a load that depends on the state (wind drag: each RK4 stage would
call back into Python) and the physics engine's plant; :class:`BatchUnsupported` says so,
and the sweep runs such a scenario one draw at a time. numba is an optional dependency
(``pip install numba``): without it the batch refuses in one line.
"""

from dataclasses import dataclass
import math
from typing import Dict, List, Optional, Sequence

import numpy as np

from wmr_backstepping.core.dynamic import (
    backstepping_law, DynamicGains, euler, filter_step, inverse_dynamics_law, MODES,
    VelocityController)
from wmr_backstepping.core.kernel import KERNELS
from wmr_backstepping.core.kinematic import position_law
from wmr_backstepping.core.model import (
    carried_yaw, DynamicParameters, point_ahead, rk4_loaded, stage_loads)
from wmr_backstepping.core.odometry import arc_step, wheels_to_body
from wmr_backstepping.messages.fields import stamp_seconds
from wmr_backstepping.runtime.lockstep import crossed
from wmr_backstepping.runtime.plant import (
    CommandQueue, Plant, quantize, saturate, substep_starts, wheel_advance)
from wmr_backstepping.runtime.reference import reference_points
from wmr_backstepping.runtime.simulator import Scenario
from wmr_backstepping.runtime.stages import PositionStage, VelocityStage

try:
    import numba
    from numba.extending import register_jitable
except ImportError:  # an optional dependency: simulate_batch refuses without it
    numba = None

#: The command that installs the compiler the batch needs.
INSTALL = 'pip install numba'

#: A draw's outcome: run to the end, the model's state or the wheel angles left the floats.
OK, DIVERGED_STATE, DIVERGED_MEASUREMENT = 0, 1, 2

#: Signals recorded per draw with ``record=True``, named as in ``SimulationResult``.
RECORDED = ('x', 'y', 'yaw', 'u', 'w', 'odom_x', 'odom_y', 'odom_yaw', 'odom_u', 'odom_w',
            'u_c', 'w_c', 'u_ref', 'w_ref', 'force_hat', 'torque_hat')


class BatchUnsupported(ValueError):
    """A scenario the batch simulator cannot step (the message says what to use)."""


def require_numba() -> None:
    """
    Refuse in one line when numba is missing.

    :raises BatchUnsupported: numba cannot be imported
    """
    if numba is None:
        raise BatchUnsupported('the batch simulator needs numba: {}'.format(INSTALL))


class _TimingLaw(VelocityController):
    """A velocity law that records what the velocity stage asks of it, and sends zero."""

    mode = 'timing'

    def __init__(self, dynamics: DynamicParameters, gains: DynamicGains) -> None:
        super().__init__(dynamics, gains)
        self.steps: List[float] = []
        self.restarted = False

    def reset(self, tau=(0.0, 0.0), d_hat=(0.0, 0.0)) -> None:
        """Note the restart."""
        super().reset(tau, d_hat)
        self.restarted = True

    def step(self, v_c, v, dt: float):
        """Note the sample's length."""
        self.steps.append(dt)
        return (0.0, 0.0)


@dataclass
class Schedule:
    """
    What every draw of a scenario shares, instant by instant (K periods, S substeps each).

    :param times: each instant's stamp [s], (K + 1)
    :param plant_times: the plant's time at each instant [s] (the odometry's clock)
    :param desired: h_d and h_d' the position stage answers each instant with, (K + 1, 4)
    :param recorded_desired: h_d the simulator records at each instant, (K + 1, 2)
    :param stopped: the position stage has no reference (it sends zero)
    :param restart: the velocity stage restarts its law before the instant's sample
    :param sub_count: the law's sub-steps at each instant
    :param sub_dt: their length [s]
    :param transition: the command filter's transition matrix for ``sub_dt``, (K + 1, 4)
    :param substep_times: each plant substep's start [s], (K, S)
    :param substep: each period's substep length [s], (K,)
    :param loads: force and torque at each RK4 stage of each substep, (K, S, 8)
    :param due: the commands due by each substep, counted from the first, (K, S)
    """

    times: np.ndarray
    plant_times: np.ndarray
    desired: np.ndarray
    recorded_desired: np.ndarray
    stopped: np.ndarray
    restart: np.ndarray
    sub_count: np.ndarray
    sub_dt: np.ndarray
    transition: np.ndarray
    substep_times: np.ndarray
    substep: np.ndarray
    loads: np.ndarray
    due: np.ndarray

    @staticmethod
    def check(scenario: Scenario) -> None:
        """
        Refuse a scenario the batch does not step.

        :param scenario: the experiment
        :raises BatchUnsupported: the physics engine's plant, or a load of the state
        """
        if scenario.engine != 'model':
            raise BatchUnsupported(
                'the batch simulator steps the model plant, not engine {!r}: run it one draw '
                'at a time'.format(scenario.engine))
        disturbance = scenario.plant.disturbance
        if getattr(disturbance, 'depends_on_state', True):
            raise BatchUnsupported(
                'the batch simulator takes loads of time alone; {} depends on the state: run '
                'it one draw at a time'.format(type(disturbance).__name__))

    @classmethod
    def of(cls, scenario: Scenario) -> 'Schedule':
        """
        Take a scenario's schedule from the pieces ``simulate`` runs.

        :param scenario: the experiment
        :returns: its schedule
        :raises BatchUnsupported: a plant or load the batch does not step
        """
        cls.check(scenario)
        config = scenario.plant
        disturbance = config.disturbance
        period = scenario.control_period
        steps = int(round(scenario.duration / period))
        count = len(substep_starts(0.0, period, config.integration_step)[0])
        step_ns = int(round(period * 1e9))
        plant_times = np.array([k * step_ns / 1e9 for k in range(steps + 1)])
        times = np.array([stamp_seconds(value) for value in plant_times])
        position = PositionStage(scenario.kinematic, scenario.kinematic_timeout, lock_step=True)
        law = _TimingLaw(scenario.controller_robot.dynamics, scenario.dynamic)
        velocity = VelocityStage(law, scenario.controller_robot, period,
                                 scenario.dynamic_timeout)

        def publish_reference(step: int) -> None:
            position.add_reference(reference_points(
                scenario.trajectory, int(round(step * period * 1e9)),
                scenario.trajectory_start, period, scenario.preview_steps))

        desired = np.zeros((steps + 1, 4))
        recorded = np.zeros((steps + 1, 2))
        stopped = np.zeros(steps + 1, dtype=np.bool_)
        restart = np.zeros(steps + 1, dtype=np.bool_)
        sub_count = np.zeros(steps + 1, dtype=np.int64)
        sub_dt = np.zeros(steps + 1)
        transition = np.zeros((steps + 1, 4))
        substep_times = np.zeros((steps, count))
        loads = np.zeros((steps, count, 8))
        substep = np.zeros(steps)
        due = np.zeros((steps, count), dtype=np.int64)
        queue = CommandQueue(config.command_latency)
        start = config.initial_state
        done = 0
        publish_reference(0)
        for k in range(steps + 1):
            t = float(times[k])
            if not position.references.has(t):
                raise BatchUnsupported('no reference of instant {:g} s in lock-step: the '
                                       'scenario does not run'.format(t))
            sample, _ = position.reference_at(t)
            stopped[k] = sample is None
            if sample is not None:
                desired[k] = (*sample.position, *sample.velocity)
            recorded[k] = position.references.desired(t)[1].position
            law.steps.clear()
            law.restarted = False
            velocity.add_odom(t, (0.0, 0.0))
            velocity.add_velocity_reference(t, (0.0, 0.0))
            if len(law.steps) == 0 or len(set(law.steps)) != 1:
                raise BatchUnsupported('the velocity stage did not sample instant {:g} s '
                                       'once'.format(t))
            restart[k] = law.restarted
            sub_count[k] = len(law.steps)
            sub_dt[k] = law.steps[0]
            transition[k] = law.filter.transition(sub_dt[k])
            if k == steps:
                break
            if crossed(k + 1, period, scenario.clock_period):
                publish_reference(k + 1)
            t0 = float(plant_times[k])
            queue.push(t0, k)
            starts, h = substep_starts(t0, period, config.integration_step)
            for i, ts in enumerate(starts):
                substep_times[k, i] = ts
                done += len(queue.due(ts))
                due[k, i] = done
                loads[k, i] = stage_loads(disturbance, ts, h, start)
            substep[k] = h
        return cls(times, plant_times, desired, recorded, stopped, restart, sub_count, sub_dt,
                   transition, substep_times, substep, loads, due)


@dataclass
class BatchResult:
    """
    Every draw's run.

    :param times: the instants [s], (K + 1)
    :param desired: h_d at each instant [m], (K + 1, 2)
    :param h: the point h of each draw's true state [m], (N, K + 1, 2)
    :param status: :data:`OK`, :data:`DIVERGED_STATE` or :data:`DIVERGED_MEASUREMENT`
    :param failed_at: when a draw diverged [s] (nan for OK)
    :param signals: name -> (N, K + 1) for :data:`RECORDED`, with ``record``; else empty
    """

    times: np.ndarray
    desired: np.ndarray
    h: np.ndarray
    status: np.ndarray
    failed_at: np.ndarray
    signals: Dict[str, np.ndarray]

    def distance_error(self, draw: int) -> np.ndarray:
        """
        Return |h_d - h| of one draw at each instant [m], as ``SimulationResult`` has it.

        :param draw: index
        :returns: (K + 1)
        """
        return np.hypot(self.desired[:, 0] - self.h[draw, :, 0],
                        self.desired[:, 1] - self.h[draw, :, 1])

    def message(self, draw: int) -> str:
        """
        Say why a draw failed, as the plant says it.

        :param draw: index
        :returns: the message; empty for OK
        """
        if self.status[draw] == DIVERGED_STATE:
            return 'PlantDiverged: the model diverged at t = {:.3f} s'.format(
                self.failed_at[draw])
        if self.status[draw] == DIVERGED_MEASUREMENT:
            return 'PlantDiverged: the measurement diverged at t = {:.3f} s'.format(
                self.failed_at[draw])
        return ''


def draw_noise(scenario: Scenario, seeds: Sequence[int], schedule: Schedule) -> np.ndarray:
    """
    Return the standard normals the plant of each seed draws over the scenario, in order.

    Two at each instant (u, then w) when the plant has velocity noise, none without.

    :param scenario: the experiment
    :param seeds: the plants' noise seeds
    :param schedule: the scenario's schedule (it counts the instants)
    :returns: (len(seeds), 2 (K + 1)) or (len(seeds), 0)
    """
    if not any(value > 0.0 for value in scenario.plant.velocity_noise):
        return np.zeros((len(seeds), 0))
    count = 2 * len(schedule.times)
    return np.stack([np.random.default_rng(int(seed)).standard_normal(count)
                     for seed in seeds])


def simulate_batch(scenario: Scenario, believed: Sequence[Sequence[float]],
                   seeds: Sequence[int], record: bool = False,
                   schedule: Optional[Schedule] = None,
                   noise: Optional[np.ndarray] = None) -> BatchResult:
    """
    Run a scenario for N draws at once, unchecked (the caller checks each draw's gains).

    :param scenario: the experiment; its ``controller_robot`` gives the believed mass and
        inertia, its plant everything but the noise seed
    :param believed: each draw's th1..th6 of the velocity loop, (N, 6)
    :param seeds: each draw's plant noise seed, (N,)
    :param record: keep :data:`RECORDED` per draw (memory: 16 x 8 bytes an instant)
    :param schedule: the scenario's schedule, when the caller has it already
    :param noise: the draws' standard normals (:func:`draw_noise` of these seeds), when the
        caller has them already
    :returns: every draw's run
    :raises BatchUnsupported: numba is missing, or the scenario is one the batch does not step
    """
    require_numba()
    schedule = schedule or Schedule.of(scenario)
    thetas = np.ascontiguousarray(believed, dtype=np.float64).reshape(-1, 6)
    seeds = [int(seed) for seed in seeds]
    if len(seeds) != len(thetas):
        raise ValueError('one seed per draw: {} seeds for {} draws'.format(
            len(seeds), len(thetas)))
    config = scenario.plant
    plant = Plant(config)
    steps = len(schedule.times) - 1
    noisy = config.velocity_noise[0] > 0.0 or config.velocity_noise[1] > 0.0
    drawn = draw_noise(scenario, seeds, schedule) if noise is None else noise
    true = config.robot
    constants = np.array([
        *true.dynamics.as_tuple(), true.mass, true.inertia, plant.kinematics.wheel_radius,
        plant.kinematics.track, plant.kinematics.counts_per_rad,
        1.0 if config.encoder_ticks > 0 else 0.0, config.velocity_noise[0],
        config.velocity_noise[1], config.max_linear, config.max_angular,
        config.cmd_vel_timeout, config.initial_state.x, config.initial_state.y,
        config.initial_state.yaw, config.initial_state.u, config.initial_state.w,
        1.0 if noisy else 0.0])
    g, k = scenario.dynamic, scenario.kinematic
    gains = np.array([k.a, k.kx, k.ky, k.lx, k.ly, *g.k1, *g.k2, *g.gamma, *g.k_id,
                      *g.gamma_id, scenario.controller_robot.mass,
                      scenario.controller_robot.inertia, g.filter_frequency])
    count = len(thetas)
    h = np.zeros((count, steps + 1, 2))
    status = np.zeros(count, dtype=np.int64)
    failed_at = np.full(count, math.nan)
    signals = np.zeros((count, steps + 1, len(RECORDED)) if record else (count, 0, 0))
    _compiled()(MODES.index(scenario.mode), constants, gains, thetas, drawn, schedule.times,
                schedule.plant_times, schedule.desired, schedule.stopped, schedule.restart,
                schedule.sub_count, schedule.sub_dt, schedule.transition,
                schedule.substep_times, schedule.substep, schedule.loads, schedule.due, h,
                status, failed_at, signals, record)
    recorded = {name: signals[:, :, i] for i, name in enumerate(RECORDED)} if record else {}
    return BatchResult(schedule.times, schedule.recorded_desired, h, status, failed_at,
                       recorded)


def _run_draws(mode, constants, gains, thetas, drawn, times, plant_times, desired, stopped,
               restart, sub_count, sub_dt, transition, substep_times, substep, loads, due,
               h_out, status, failed_at, signals, record):
    """Step every draw through the schedule (compiled by numba; see simulate_batch)."""
    th1, th2, th3, th4, th5, th6 = (constants[0], constants[1], constants[2], constants[3],
                                    constants[4], constants[5])
    mass, inertia, radius, track = constants[6], constants[7], constants[8], constants[9]
    per_rad, encoder = constants[10], constants[11] > 0.0
    noise_u, noise_w = constants[12], constants[13]
    max_linear, max_angular, timeout = constants[14], constants[15], constants[16]
    noisy = constants[22] > 0.0
    half_track = 0.5 * track
    a, kx, ky, lx, ly = gains[0], gains[1], gains[2], gains[3], gains[4]
    k1u, k1w, k2u, k2w, gu, gw = gains[5], gains[6], gains[7], gains[8], gains[9], gains[10]
    kidu, kidw, gidu, gidw = gains[11], gains[12], gains[13], gains[14]
    believed_mass, believed_inertia = gains[15], gains[16]
    adaptive = mode == 2
    steps = len(times) - 1
    substeps = substep_times.shape[1]
    commands = np.zeros((steps + 1, 2))
    finite = np.zeros(steps + 1, dtype=np.bool_)
    for n in range(thetas.shape[0]):
        b1, b2, b3, b4, b5, b6 = (thetas[n, 0], thetas[n, 1], thetas[n, 2], thetas[n, 3],
                                  thetas[n, 4], thetas[n, 5])
        x, y, yaw, u, w = constants[17], constants[18], constants[19], constants[20], \
            constants[21]
        left, right = 0.0, 0.0
        # The encoders' odometry: at the initial pose, its baseline the first reading.
        ox, oy, oyaw, ou, ow = x, y, yaw, 0.0, 0.0
        last_time, last_left, last_right = plant_times[0], 0.0, 0.0
        tau_u, tau_w, d_u, d_w = 0.0, 0.0, 0.0, 0.0
        fu, fu_rate, fw, fw_rate, started = 0.0, 0.0, 0.0, 0.0, False
        acting_u, acting_w, since, has_since, popped = 0.0, 0.0, 0.0, False, 0
        # The first measurement (instant 0).
        if encoder:
            last_left, last_right = quantize(left, per_rad), quantize(right, per_rad)
            mx, my, myaw, mu, mw = ox, oy, oyaw, ou, ow
        else:
            mx, my, myaw, mu, mw = x, y, yaw, u, w
        if noisy:
            mu += noise_u * drawn[n, 0]
            mw += noise_w * drawn[n, 1]
        for k in range(steps + 1):
            myaw = carried_yaw(myaw)
            if stopped[k]:
                uc, wc = 0.0, 0.0
            else:
                uc, wc = position_law(a, kx, ky, lx, ly, mx, my, myaw, desired[k, 0],
                                      desired[k, 1], desired[k, 2], desired[k, 3])
            if restart[k]:
                tau_u, tau_w, started = 0.0, 0.0, False
            dt = sub_dt[k]
            f11, f12, f21, f22 = (transition[k, 0], transition[k, 1], transition[k, 2],
                                  transition[k, 3])
            for _ in range(sub_count[k]):
                if mode == 3:
                    tau_u, tau_w = uc, wc
                    continue
                if not started:
                    fu, fu_rate, fw, fw_rate, started = mu, 0.0, mw, 0.0, True
                fu, fu_rate, vf_u, vd_u, vdd_u = filter_step(f11, f12, f21, f22, gains[17],
                                                             fu, fu_rate, uc)
                fw, fw_rate, vf_w, vd_w, vdd_w = filter_step(f11, f12, f21, f22, gains[17],
                                                             fw, fw_rate, wc)
                if mode == 0:
                    rates = backstepping_law(b1, b2, b3, b4, b5, b6, k1u, k1w, k2u, k2w, gu,
                                             gw, vf_u, vf_w, vd_u, vd_w, vdd_u, vdd_w, mu, mw,
                                             tau_u, tau_w, d_u, d_w)
                    tau_u, tau_w = euler((tau_u, tau_w), (rates[0], rates[1]), dt)
                    d_u, d_w = euler((d_u, d_w), (rates[2], rates[3]), dt)
                else:
                    law = inverse_dynamics_law(
                        b1, b2, b3, b4, b5, b6, kidu, kidw, gidu if adaptive else 0.0,
                        gidw if adaptive else 0.0, vf_u, vf_w, vd_u, vd_w, mu, mw,
                        d_u if adaptive else 0.0, d_w if adaptive else 0.0, dt)
                    tau_u, tau_w = law[0], law[1]
                    if adaptive:
                        d_u, d_w = law[2], law[3]
            hx, hy = point_ahead(x, y, yaw, a)
            h_out[n, k, 0] = hx
            h_out[n, k, 1] = hy
            if record:
                row = (x, y, yaw, u, w, mx, my, myaw, mu, mw, uc, wc, tau_u, tau_w,
                       d_u * believed_mass, d_w * believed_inertia)
                for i in range(16):
                    signals[n, k, i] = row[i]
            if k == steps:
                break
            # The plant takes the command (refused when not finite) and integrates.
            finite[k] = math.isfinite(tau_u) and math.isfinite(tau_w)
            commands[k, 0] = saturate(tau_u, max_linear)
            commands[k, 1] = saturate(tau_w, max_angular)
            diverged = False
            for i in range(substeps):
                ts = substep_times[k, i]
                while popped < due[k, i]:
                    if finite[popped]:
                        acting_u, acting_w = commands[popped, 0], commands[popped, 1]
                        since, has_since = ts, True
                    popped += 1
                cu, cw = acting_u, acting_w
                if not has_since or ts - since > timeout:
                    cu, cw = 0.0, 0.0
                after = rk4_loaded(th1, th2, th3, th4, th5, th6, mass, inertia, x, y, yaw, u,
                                   w, cu, cw, substep[k], loads[k, i, 0], loads[k, i, 1],
                                   loads[k, i, 2], loads[k, i, 3], loads[k, i, 4],
                                   loads[k, i, 5], loads[k, i, 6], loads[k, i, 7])
                if not math.isfinite(after[0] + after[1] + after[2] + after[3] + after[4]):
                    status[n], failed_at[n], diverged = DIVERGED_STATE, ts, True
                    break
                left, right = wheel_advance(left, right, u, w, after[3], after[4], substep[k],
                                            radius, half_track)
                x, y, yaw, u, w = after[0], after[1], after[2], after[3], after[4]
            if diverged:
                break
            now = plant_times[k + 1]
            if not (math.isfinite(left * per_rad) and math.isfinite(right * per_rad)):
                status[n], failed_at[n] = DIVERGED_MEASUREMENT, now
                break
            if encoder:
                q_left, q_right = quantize(left, per_rad), quantize(right, per_rad)
                elapsed = now - last_time
                if elapsed > 0.0:
                    d_left, d_right = q_left - last_left, q_right - last_right
                    distance, dyaw = wheels_to_body(d_left, d_right, radius, track)
                    ox, oy, oyaw = arc_step(ox, oy, oyaw, distance, dyaw)
                    ou, ow = wheels_to_body(d_left / elapsed, d_right / elapsed, radius, track)
                    last_time, last_left, last_right = now, q_left, q_right
                mx, my, myaw, mu, mw = ox, oy, oyaw, ou, ow
            else:
                mx, my, myaw, mu, mw = x, y, yaw, u, w
            if noisy:
                mu += noise_u * drawn[n, 2 * (k + 1)]
                mw += noise_w * drawn[n, 2 * (k + 1) + 1]


_COMPILED = []


def _compiled():
    """Return the compiled stepper, compiling the kernels and it on first use."""
    if not _COMPILED:
        for function in KERNELS:
            register_jitable(function)
        # nogil: a Dask worker's threads step their draws side by side.
        _COMPILED.append(numba.njit(nogil=True)(_run_draws))
    return _COMPILED[0]
