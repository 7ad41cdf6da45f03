"""
Robustness sweep: ``compare --sweep N [--seed S] [--model-error E] [--jobs J]``.

Runs a scenario N times per velocity-loop mode in the core's pure simulator (which runs a
scenario file exactly as the graph does), each run with its own drawn model error and
sensor noise. The batch simulator (:mod:`wmr_backstepping.runtime.batch`) steps up to
:data:`BATCH_CHUNK` draws of a mode at once, each the scalar simulator's run to the bit;
where it does not step the scenario (a load of the state, the physics engine) or numba is
missing, the draws run one per task in the scalar simulator (``simulator``):

- run ``i`` draws, from ``numpy.random.default_rng(seed + i)``, six factors
  ``1 + U(-e, e)`` (one per parameter, in the order th1..th6) and then the plant's noise
  seed (an integer below 2**31, replacing the file's ``seed``); the controller believes
  ``theta = true theta x factors``, where the true theta is the plant's (the file's
  ``dynamic_controller`` model is replaced; its mass and inertia stay). Every mode of a run
  gets the same draw, so the modes are compared on identical conditions;
- the scenario file must have sensor noise on (``sim_plant`` ``velocity_noise``): the sweep
  refuses a noise-free file rather than adding noise the graph would not have;
- the start-up gain/rate check
  (:func:`~wmr_backstepping.runtime.simulator.check_scenario`, the one
  :func:`~wmr_backstepping.runtime.simulator.simulate` makes: the believed model, the
  gains, the period, the plant's latency and measurement path) refusing the nominal model
  (no error) is an error for the whole sweep; refusing a drawn model counts that run as
  ``refused``;
- a run whose plant diverges (:class:`~wmr_backstepping.runtime.plant.PlantDiverged`) or
  whose distance error becomes non-finite is counted as ``diverged``.

Refused and diverged runs are failures: their error counts as infinite in the median, the
90th percentile and the worst case (so a mode with more than 10 % failures has an infinite
90th percentile). The measure is the distance-error RMS from the disturbance onset to the
end. The claim checked: the proposed controller's (``backstepping``) 90th percentile is
below every baseline's median. Writes ``sweep.md``, ``sweep.json`` and ``sweep.png``.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
import json
import math
import multiprocessing
import os
from pathlib import Path
import socket
import textwrap
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from wmr_backstepping.analysis.figures import ERROR_FLOOR, new_figure, save_figure
from wmr_backstepping.analysis.report import format_value, json_ready
from wmr_backstepping.config.parameters import ConfigError, names_node
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.core.cache import RecentCache
from wmr_backstepping.core.dynamic import MODE_NAMES, MODES
from wmr_backstepping.core.metrics import run_summary
from wmr_backstepping.core.model import DynamicParameters
from wmr_backstepping.runtime.plant import PlantDiverged
from wmr_backstepping.runtime.simulator import check_scenario, Scenario, simulate

#: The sweep's scenario: the paper's circle with encoder quantization, latency and noise.
DEFAULT_PARAMS = 'paper_circle_realistic.yaml'

#: Largest relative model error per parameter drawn by default (+-20 %).
DEFAULT_MODEL_ERROR = 0.2

#: The proposed controller; every other mode is a baseline.
PROPOSED = 'backstepping'

#: Run outcomes: simulated to the end, the plant or error diverged, the check refused it.
OK, DIVERGED, REFUSED = 'ok', 'diverged', 'refused'

#: Names of th1..th6 for tables.
THETA_NAMES = ('th1', 'th2', 'th3', 'th4', 'th5', 'th6')


@dataclass(frozen=True)
class Draw:
    """
    The conditions of one run, shared by every mode.

    :param run: run index
    :param rng_seed: seed of the generator the draw came from (``seed + run``)
    :param factors: believed / true value per parameter th1..th6
    :param believed: the controller's th1..th6
    :param plant_seed: seed of the plant's sensor noise
    """

    run: int
    rng_seed: int
    factors: Tuple[float, ...]
    believed: Tuple[float, ...]
    plant_seed: int


def draw_conditions(true_theta: Sequence[float], seed: int, run: int,
                    model_error: float) -> Draw:
    """
    Draw the believed model and the noise seed of one run.

    :param true_theta: the plant's th1..th6
    :param seed: the sweep's seed
    :param run: run index (the generator is ``default_rng(seed + run)``)
    :param model_error: largest relative error per parameter, in [0, 1)
    :returns: the draw
    """
    rng = np.random.default_rng(seed + run)
    factors = 1.0 + rng.uniform(-model_error, model_error, size=6)
    plant_seed = int(rng.integers(0, 2 ** 31))
    believed = tuple(float(value * factor) for value, factor in zip(true_theta, factors))
    return Draw(run, seed + run, tuple(float(f) for f in factors), believed, plant_seed)


@dataclass(frozen=True)
class RunOutcome:
    """
    One mode's result on one run.

    :param run: run index
    :param mode: controller mode
    :param status: :data:`OK`, :data:`DIVERGED` or :data:`REFUSED`
    :param rms_after: distance-error RMS after the disturbance onset [m] (inf unless OK)
    :param max_after: largest distance error after the onset [m] (inf unless OK)
    :param final_error: distance error at the end [m] (inf unless OK)
    :param believed: th1..th6 the controller was built with
    :param plant_seed: the noise seed the plant ran with
    :param message: why it failed (empty when OK)
    """

    run: int
    mode: str
    status: str
    rms_after: float
    max_after: float
    final_error: float
    believed: Tuple[float, ...]
    plant_seed: int
    message: str = ''


@dataclass(frozen=True)
class ModeStatistics:
    """
    The distribution of one mode's error after the disturbance.

    :param runs: number of runs
    :param diverged: runs whose plant or error diverged
    :param refused: runs the start-up check refused
    :param median: median of the RMS after the onset [m] (failures infinite)
    :param p90: 90th percentile [m] (failures infinite)
    :param worst: largest [m] (inf when any run failed)
    """

    runs: int
    diverged: int
    refused: int
    median: float
    p90: float
    worst: float


def percentile(values: Sequence[float], q: float) -> float:
    """
    Return a percentile that allows infinite values (numpy's linear interpolation).

    ``numpy.percentile`` gives nan between two infinite values; here a percentile that
    reaches an infinite value is infinite.

    :param values: samples, some possibly ``inf``
    :param q: percentile in [0, 100]
    :returns: the percentile (nan for no samples)
    """
    ordered = np.sort(np.asarray(values, dtype=float))
    if len(ordered) == 0:
        return math.nan
    position = (len(ordered) - 1) * q / 100.0
    low, high = int(math.floor(position)), int(math.ceil(position))
    fraction = position - low
    if fraction == 0.0 or low == high:
        return float(ordered[low])
    if not math.isfinite(ordered[high]):
        return math.inf
    return float(ordered[low] + fraction * (ordered[high] - ordered[low]))


def statistics(errors: Sequence[float], outcomes: Sequence[RunOutcome]) -> ModeStatistics:
    """
    Summarize one mode's runs.

    :param errors: RMS after the onset per run [m], inf for failures
    :param outcomes: the runs
    :returns: the statistics
    """
    return ModeStatistics(
        runs=len(outcomes), diverged=sum(o.status == DIVERGED for o in outcomes),
        refused=sum(o.status == REFUSED for o in outcomes),
        median=percentile(errors, 50.0), p90=percentile(errors, 90.0),
        worst=float(np.max(errors)) if len(errors) else math.nan)


@dataclass
class SweepResult:
    """
    Every run of a sweep.

    :param params: the parameter file
    :param runs: runs per mode
    :param seed: the sweep's seed
    :param model_error: largest relative error per parameter
    :param duration: length of each run [s]
    :param onset: disturbance onset [s]
    :param true_theta: the plant's th1..th6
    :param draws: the conditions of each run
    :param outcomes: mode -> one outcome per run, in run order
    :param jobs: worker processes used
    :param elapsed: wall time of the simulations [s]
    :param simulator: what ran the draws: ``batch`` or ``scalar``
    :param batch_refusal: why the batch simulator did not (empty when it did, or was not
        asked to)
    :param workers: where the tasks ran
    """

    params: str
    runs: int
    seed: int
    model_error: float
    duration: float
    onset: float
    true_theta: Tuple[float, ...]
    draws: List[Draw]
    outcomes: Dict[str, List[RunOutcome]] = field(default_factory=dict)
    jobs: int = 1
    elapsed: float = 0.0
    simulator: str = 'scalar'
    batch_refusal: str = ''
    workers: str = ''

    @property
    def modes(self) -> List[str]:
        """Return the modes, in the order run."""
        return list(self.outcomes)

    def errors(self, mode: str) -> np.ndarray:
        """
        Return one mode's RMS after the onset per run, failures infinite.

        :param mode: controller mode
        :returns: [m] in run order
        """
        return np.array([o.rms_after if o.status == OK else math.inf
                         for o in self.outcomes[mode]])

    def statistics(self) -> Dict[str, ModeStatistics]:
        """Return the statistics of every mode."""
        return {mode: statistics(self.errors(mode), runs) for mode, runs in
                self.outcomes.items()}

    def claim(self) -> Optional[Dict[str, Any]]:
        """
        Check the proposed controller's 90th percentile against every baseline's median.

        :returns: ``proposed_p90``, ``baseline_medians`` and ``holds``; None when the
            proposed mode or every baseline is missing
        """
        stats = self.statistics()
        baselines = {mode: s.median for mode, s in stats.items() if mode != PROPOSED}
        if PROPOSED not in stats or not baselines:
            return None
        p90 = stats[PROPOSED].p90
        return {'proposed_p90': p90, 'baseline_medians': baselines,
                'holds': bool(all(p90 < median for median in baselines.values()))}

    def to_json(self) -> Dict[str, Any]:
        """Return everything as JSON-ready data (infinite and nan values as null)."""
        def ready(value: Any) -> Any:
            if isinstance(value, dict):
                return {key: ready(item) for key, item in value.items()}
            if isinstance(value, (list, tuple)):
                return [ready(item) for item in value]
            return json_ready(value)

        claim = self.claim()
        return ready({
            'params': self.params, 'runs': self.runs, 'seed': self.seed,
            'model_error': self.model_error, 'duration': self.duration,
            'disturbance_onset': self.onset, 'jobs': self.jobs, 'elapsed_s': self.elapsed,
            'simulator': self.simulator, 'batch_refusal': self.batch_refusal,
            'workers': self.workers,
            'true_theta': list(self.true_theta), 'modes': self.modes,
            'draws': [asdict(draw) for draw in self.draws],
            'statistics': {mode: asdict(s) for mode, s in self.statistics().items()},
            'claim': claim,
            'outcomes': {mode: [asdict(o) for o in runs] for mode, runs in
                         self.outcomes.items()},
        })


def sweep_scenario(document: Mapping[str, Any], draw: Draw, mode: str,
                   duration: Optional[float]) -> Scenario:
    """
    Build one run's scenario: the file's, with the drawn belief and noise seed.

    :param document: the parsed parameter file
    :param draw: the run's conditions
    :param mode: controller mode
    :param duration: override of the scenario length [s]
    :returns: the scenario
    """
    return with_draw(mode_scenario(document, mode, duration), draw)


def mode_scenario(document: Mapping[str, Any], mode: str,
                  duration: Optional[float]) -> Scenario:
    """
    Build the file's scenario for one mode.

    :param document: the parsed parameter file
    :param mode: controller mode
    :param duration: override of the scenario length [s]
    :returns: the scenario
    """
    scenario = load_scenario(document)
    scenario.mode = mode
    if duration is not None:
        scenario.duration = duration
    return scenario


def with_draw(scenario: Scenario, draw: Draw) -> Scenario:
    """
    Return a scenario with a run's drawn belief and noise seed.

    :param scenario: the file's scenario of a mode
    :param draw: the run's conditions
    :returns: a copy: the controller believes ``draw.believed``, the plant's noise seed is
        ``draw.plant_seed``
    """
    return replace(scenario, plant=replace(scenario.plant, seed=draw.plant_seed),
                   controller_robot=replace(scenario.controller_robot,
                                            dynamics=DynamicParameters(*draw.believed)))


def simulate_run(document: Mapping[str, Any], draw: Draw, mode: str,
                 duration: Optional[float]) -> RunOutcome:
    """
    Run one mode on one draw; a refusal or a divergence is an outcome, not an exception.

    Top level and with picklable arguments, so that spawned workers can run it.

    :param document: the parsed parameter file
    :param draw: the run's conditions
    :param mode: controller mode
    :param duration: override of the scenario length [s]
    :returns: the outcome
    """
    scenario = sweep_scenario(document, draw, mode, duration)
    refusal = check_refusal(scenario)
    if refusal:
        return failed_outcome(draw, mode, REFUSED, refusal)
    with np.errstate(all='ignore'):
        try:
            result = simulate(scenario, check_stability=False)
        except (ArithmeticError, ValueError) as exc:  # PlantDiverged, math domain errors
            kind = 'PlantDiverged' if isinstance(exc, PlantDiverged) else type(exc).__name__
            return failed_outcome(draw, mode, DIVERGED, '{}: {}'.format(kind, exc))
    return judged_outcome(draw, mode, result['t'], result.distance_error,
                          result.disturbance_onset)


def check_refusal(scenario: Scenario) -> str:
    """
    Make the check ``simulate`` makes, so that a refusal is told apart from a divergence.

    :param scenario: the run (its believed model, gains, period, latency, measurement path)
    :returns: the check's refusal; empty when it accepts
    """
    try:
        check_scenario(scenario)
    except ValueError as exc:
        return str(exc)
    return ''


def failed_outcome(draw: Draw, mode: str, status: str, message: str) -> RunOutcome:
    """
    Return the outcome of a run that was refused or diverged.

    :param draw: the run's conditions
    :param mode: controller mode
    :param status: :data:`REFUSED` or :data:`DIVERGED`
    :param message: why
    :returns: the outcome, its errors infinite
    """
    return RunOutcome(draw.run, mode, status, math.inf, math.inf, math.inf, draw.believed,
                      draw.plant_seed, message)


def judged_outcome(draw: Draw, mode: str, t: np.ndarray, error: np.ndarray,
                   onset: float) -> RunOutcome:
    """
    Judge a run that reached its end: diverged where its error is not finite, else its metrics.

    :param draw: the run's conditions
    :param mode: controller mode
    :param t: its instants [s]
    :param error: its distance error at each [m]
    :param onset: the disturbance's onset [s]
    :returns: the outcome
    """
    with np.errstate(all='ignore'):
        if not np.all(np.isfinite(error)):
            first = int(np.argmax(~np.isfinite(error)))
            return failed_outcome(draw, mode, DIVERGED, 'the distance error is not finite '
                                  'from t = {:.3f} s'.format(float(t[first])))
        metrics = run_summary(t, error, onset)
    return RunOutcome(draw.run, mode, OK, float(metrics['rms_after']),
                      float(metrics['max_after']), float(metrics['final_error']),
                      draw.believed, draw.plant_seed)


def _simulate_task(task: Tuple[Mapping[str, Any], Draw, str, Optional[float]]) -> RunOutcome:
    return simulate_run(*task)


#: Draws a batch task takes at most, every mode (memory: about 0.7 MB a draw of 100 s at
#: 200 Hz).
BATCH_CHUNK = 100

#: What runs the draws: the batch simulator, or the scalar simulator one draw at a time;
#: ``auto`` takes the batch where it steps the scenario and numba is there.
SIMULATORS = ('auto', 'batch', 'scalar')

#: The loop gains, by node: they change neither the plant nor the timing, so draws of
#: several gain sets share one schedule.
GAINS = {'dynamic_controller': ('k1', 'k2', 'gamma', 'k_id', 'gamma_id'),
         'kinematic_controller': ('kx', 'ky', 'lx', 'ly')}

#: Scenarios and schedules a worker keeps (a schedule of 100 s at 200 Hz: about 10 MB).
_BATCH_CACHE = RecentCache(16)


def _without_gains(document: Mapping[str, Any]) -> Dict[str, Any]:
    """Return a parameter document with the loop gains (:data:`GAINS`) left out."""
    stripped = {}
    for section, content in document.items():
        names = next((names for node, names in GAINS.items()
                      if names_node(str(section), node)), ())
        parameters = dict((content or {}).get('ros__parameters') or {})
        for name in names:
            parameters.pop(name, None)
        stripped[section] = dict(content or {}, ros__parameters=parameters)
    return stripped


def _batch_setup(document: Mapping[str, Any], mode: str, duration: Optional[float]):
    """Return the scenario of a mode and its schedule, built once per worker."""
    from wmr_backstepping.runtime.batch import Schedule

    scenario = _BATCH_CACHE.get(json.dumps(['scenario', document, mode, duration],
                                           sort_keys=True, default=str),
                                lambda: mode_scenario(document, mode, duration))
    schedule = _BATCH_CACHE.get(json.dumps(['schedule', _without_gains(document), duration],
                                           sort_keys=True, default=str),
                                lambda: Schedule.of(scenario))
    return scenario, schedule


def simulate_batch_runs(document: Mapping[str, Any], draws: Sequence[Draw],
                        modes: Sequence[str], duration: Optional[float]) -> List[RunOutcome]:
    """
    Run modes on several draws in the batch simulator; the outcomes ``simulate_run`` gives.

    Each draw is checked as :func:`simulate_run` checks it (draw by draw, so that the
    modes' checks of one model share its plant Jacobians); each mode's accepted draws are
    then stepped together (:func:`~wmr_backstepping.runtime.batch.simulate_batch`). Top
    level and with picklable arguments, so that spawned workers and a cluster's workers can
    run it.

    :param document: the parsed parameter file
    :param draws: the runs' conditions
    :param modes: controller modes
    :param duration: override of the scenario length [s]
    :returns: one outcome per mode and draw, mode by mode, each in the draws' order
    """
    from wmr_backstepping.runtime.batch import draw_noise, simulate_batch
    setups = {mode: _batch_setup(document, mode, duration) for mode in modes}
    outcomes: Dict[Tuple[str, int], RunOutcome] = {}
    accepted: Dict[str, List[Draw]] = {mode: [] for mode in modes}
    for draw in draws:
        for mode in modes:
            refusal = check_refusal(with_draw(setups[mode][0], draw))
            if refusal:
                outcomes[mode, draw.run] = failed_outcome(draw, mode, REFUSED, refusal)
            else:
                accepted[mode].append(draw)
    scenario, schedule = setups[modes[0]]
    noise = draw_noise(scenario, [draw.plant_seed for draw in draws], schedule)
    row = {draw.run: i for i, draw in enumerate(draws)}
    for mode in modes:
        scenario, schedule = setups[mode]
        if not accepted[mode]:
            continue
        result = simulate_batch(scenario, [draw.believed for draw in accepted[mode]],
                                [draw.plant_seed for draw in accepted[mode]],
                                schedule=schedule,
                                noise=noise[[row[draw.run] for draw in accepted[mode]]])
        onset = scenario.plant.disturbance.onset
        for i, draw in enumerate(accepted[mode]):
            message = result.message(i)
            outcomes[mode, draw.run] = failed_outcome(draw, mode, DIVERGED, message) \
                if message else judged_outcome(draw, mode, result.times,
                                               result.distance_error(i), onset)
    return [outcomes[mode, draw.run] for mode in modes for draw in draws]


def _batch_task(task: Tuple[Mapping[str, Any], Sequence[Draw], Sequence[str],
                            Optional[float]]) -> List[RunOutcome]:
    return simulate_batch_runs(*task)


def batch_refusal(scenario: Scenario) -> str:
    """
    Say why the batch simulator cannot run a scenario.

    :param scenario: the experiment
    :returns: the reason; empty when it can
    """
    from wmr_backstepping.runtime.batch import BatchUnsupported, require_numba, Schedule
    try:
        require_numba()
        Schedule.check(scenario)
    except BatchUnsupported as exc:
        return str(exc)
    return ''


def default_jobs() -> int:
    """Return the default number of worker processes: the cores, at most 2."""
    return max(1, min(2, os.cpu_count() or 1))


#: The command that installs the distributed engine ``--scheduler`` needs.
DISTRIBUTED_INSTALL = 'pip install "dask[distributed]"'


def _reachable(address: str, timeout: float = 5.0) -> None:
    """
    Open and close a TCP connection to a scheduler's address (a refusal is at once).

    :param address: ``tcp://host:port`` or ``host:port``
    :param timeout: [s]
    :raises OSError: nothing answers there
    """
    host, _, port = address.split('://')[-1].rpartition(':')
    with socket.create_connection((host.strip('[]'), int(port)), timeout=timeout):
        pass


class Workers:
    """
    Where a sweep's tasks run: this process, local worker processes, or a Dask cluster.

    Kept open across sweeps (tuning runs one per candidate), so that the workers start and
    compile the batch simulator once. Dask distributed, not Ray: a pure-Python package
    whose cluster is two commands on any machine with this package installed
    (``dask scheduler``, ``dask worker ADDRESS``), and whose ``Client.map`` is the pool's
    ``map``: the same picklable tasks, the results in the tasks' order.

    :param jobs: local worker processes (spawned; 1 runs the tasks in this process); not
        used with a scheduler
    :param scheduler: a Dask scheduler's address (``tcp://host:8786``); None runs locally
    :raises ConfigError: a scheduler given without Dask installed, or one that cannot be
        reached
    """

    def __init__(self, jobs: int = 1, scheduler: Optional[str] = None) -> None:
        if jobs < 1:
            raise ConfigError('jobs must be >= 1 (got {!r})'.format(jobs))
        self.jobs = jobs
        self.scheduler = scheduler
        self._pool: Optional[ProcessPoolExecutor] = None
        self._client = None
        if scheduler is not None:
            try:
                from distributed import Client
            except ImportError:
                raise ConfigError('--scheduler needs Dask distributed: {}'.format(
                    DISTRIBUTED_INSTALL)) from None
            try:
                _reachable(scheduler)
                self._client = Client(scheduler, timeout=30, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise ConfigError('cannot reach the Dask scheduler {}: {}'.format(
                    scheduler, exc)) from None
            self.jobs = max(1, sum(self._client.nthreads().values()))

    def __enter__(self) -> 'Workers':
        """Return the workers."""
        return self

    def __exit__(self, *_) -> None:
        """Stop what was started."""
        self.close()

    def run(self, function, tasks: Sequence[Any]) -> List[Any]:
        """
        Run ``function`` on every task; return the results in the tasks' order.

        :param function: a top-level function (picklable by reference)
        :param tasks: its arguments, one each
        :returns: its results
        """
        if self._client is not None:
            return self._client.gather(self._client.map(function, list(tasks), pure=False))
        if self.jobs == 1:
            return [function(task) for task in tasks]
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.jobs,
                                             mp_context=multiprocessing.get_context('spawn'))
        return list(self._pool.map(function, tasks))

    def describe(self) -> str:
        """Say where the tasks run."""
        if self._client is not None:
            return 'Dask scheduler {} ({} worker threads)'.format(self.scheduler, self.jobs)
        return '{} worker(s)'.format(self.jobs)

    def close(self) -> None:
        """Stop the local workers, or leave the cluster (which goes on running)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None


def run_sweep(params: Any = DEFAULT_PARAMS, runs: int = 20, seed: int = 0,
              model_error: float = DEFAULT_MODEL_ERROR, modes: Sequence[str] = MODES,
              duration: Optional[float] = None, jobs: int = 1,
              simulator: str = 'auto', scheduler: Optional[str] = None,
              workers: Optional[Workers] = None) -> SweepResult:
    """
    Run the robustness sweep.

    :param params: parameter file (path or name in ``config/``) or a parsed document
    :param runs: number of runs per mode, >= 1
    :param seed: seed of run 0's draw (run i uses ``seed + i``), >= 0
    :param model_error: largest relative error per parameter, in [0, 1)
    :param modes: controller modes to run
    :param duration: override of the scenario length [s]
    :param jobs: worker processes (spawned; 1 runs everything in this process)
    :param simulator: one of :data:`SIMULATORS`: the batch simulator (chunks of
        :data:`BATCH_CHUNK` draws of a mode per task), the scalar one (a task per draw and
        mode), or the batch where it can
    :param scheduler: a Dask scheduler's address: the tasks run on its cluster (``jobs`` is
        then the cluster's worker threads)
    :param workers: where to run the tasks, kept open by the caller (``jobs`` and
        ``scheduler`` are then its)
    :returns: the runs
    :raises ConfigError: a refused parameter file, a file without sensor noise, a run that
        ends before the disturbance, or bad sweep settings
    :raises ValueError: the start-up check refuses the gains for the nominal model
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ConfigError('the sweep needs at least 1 run (got {!r})'.format(runs))
    if not isinstance(seed, int) or seed < 0:
        raise ConfigError('the sweep seed must be an integer >= 0 (got {!r})'.format(seed))
    if not (0.0 <= model_error < 1.0):
        raise ConfigError('model error must be in [0, 1) so that th1, th2, th4, th6 stay '
                          '> 0 (got {!r})'.format(model_error))
    if jobs < 1:
        raise ConfigError('jobs must be >= 1 (got {!r})'.format(jobs))
    if not modes:
        raise ConfigError('the sweep needs at least one mode')
    if simulator not in SIMULATORS:
        raise ConfigError('simulator must be one of {} (got {!r})'.format(
            ', '.join(SIMULATORS), simulator))
    document = dict(params) if isinstance(params, Mapping) else read_parameter_file(params)
    name = '<document>' if isinstance(params, Mapping) else str(params)
    nominal = load_scenario(document)
    if duration is not None:
        nominal.duration = duration
    plant = nominal.plant
    if not any(value > 0.0 for value in plant.velocity_noise):
        raise ConfigError(
            '{}: the sweep needs sensor noise on (sim_plant velocity_noise is {}); use {} or '
            'a file that sets it'.format(name, list(plant.velocity_noise), DEFAULT_PARAMS))
    onset = plant.disturbance.onset
    if not (math.isfinite(onset) and onset < nominal.duration):
        raise ConfigError(
            '{}: the sweep measures the error after the disturbance, but the run ends at '
            '{:g} s and the disturbance starts at {:g} s'.format(name, nominal.duration, onset))
    true_theta = plant.robot.dynamics.as_tuple()
    nominal.controller_robot = replace(nominal.controller_robot, dynamics=plant.robot.dynamics)
    for mode in modes:
        nominal.mode = mode
        try:
            check_scenario(nominal)
        except ValueError as exc:
            raise ValueError('nominal model refused: {}'.format(exc)) from None
    refusal = batch_refusal(nominal) if simulator != 'scalar' else ''
    if simulator == 'batch' and refusal:
        raise ConfigError('{}: {}'.format(name, refusal))
    ran = 'scalar' if simulator == 'scalar' or refusal else 'batch'
    draws = [draw_conditions(true_theta, seed, run, model_error) for run in range(runs)]
    own = workers is None
    workers = Workers(jobs, scheduler) if own else workers
    try:
        if ran == 'batch':
            size = max(1, min(BATCH_CHUNK, math.ceil(runs / workers.jobs)))
            function, tasks = _batch_task, [
                (document, draws[first:first + size], tuple(modes), duration)
                for first in range(0, runs, size)]
        else:
            function, tasks = _simulate_task, [(document, draw, mode, duration)
                                               for draw in draws for mode in modes]
        start = time.perf_counter()
        done = workers.run(function, tasks)
        elapsed = time.perf_counter() - start
        jobs, where = workers.jobs, workers.describe()
    finally:
        if own:
            workers.close()
    outcomes: Dict[str, List[RunOutcome]] = {mode: [] for mode in modes}
    for outcome in (item for part in done for item in (part if ran == 'batch' else [part])):
        outcomes[outcome.mode].append(outcome)
    for mode in modes:
        outcomes[mode].sort(key=lambda outcome: outcome.run)
    return SweepResult(name, runs, seed, model_error, nominal.duration, onset, true_theta,
                       draws, outcomes, jobs, elapsed, ran, refusal, where)


def table(result: SweepResult) -> str:
    """
    Format the statistics per mode as a Markdown table.

    :param result: from :func:`run_sweep`
    :returns: the table
    """
    lines = ['| controller | runs | diverged | refused | median [m] | 90th percentile [m] '
             '| worst [m] |', '|---|---|---|---|---|---|---|']
    for mode, s in result.statistics().items():
        lines.append('| {} | {} | {} | {} | {} | {} | {} |'.format(
            MODE_NAMES.get(mode, mode), s.runs, s.diverged, s.refused, format_value(s.median),
            format_value(s.p90), format_value(s.worst)))
    return '\n'.join(lines)


def model_error_table(result: SweepResult) -> str:
    """
    Summarize the drawn model errors per parameter as a Markdown table.

    :param result: from :func:`run_sweep`
    :returns: the table
    """
    factors = np.array([draw.factors for draw in result.draws]) - 1.0
    lines = ['| parameter | true value | smallest error | largest error | mean abs. error |',
             '|---|---|---|---|---|']
    for i, name in enumerate(THETA_NAMES):
        column = 100.0 * factors[:, i]
        lines.append('| {} | {:.6g} | {:+.1f} % | {:+.1f} % | {:.1f} % |'.format(
            name, result.true_theta[i], column.min(), column.max(),
            float(np.mean(np.abs(column)))))
    return '\n'.join(lines)


def claim_text(result: SweepResult) -> str:
    """
    Say whether the proposed controller's 90th percentile is below every baseline's median.

    :param result: from :func:`run_sweep`
    :returns: one sentence
    """
    claim = result.claim()
    if claim is None:
        return 'The claim needs the proposed mode and at least one baseline.'
    lowest = min(claim['baseline_medians'], key=claim['baseline_medians'].get)
    return ("The proposed controller's 90th percentile, {} m, {} every baseline's median "
            '(lowest: {} m, {}): the claim **{}**.'.format(
                format_value(claim['proposed_p90']),
                'is below' if claim['holds'] else 'is not below',
                format_value(claim['baseline_medians'][lowest]), MODE_NAMES.get(lowest, lowest),
                'holds' if claim['holds'] else 'fails'))


def report_text(result: SweepResult) -> str:
    """
    Write the Markdown report of a sweep.

    :param result: from :func:`run_sweep`
    :returns: the text of ``sweep.md``
    """
    return '\n'.join([
        '# Robustness sweep', '',
        'Pure simulator (core), scenario `{}`: {} runs per mode, {:g} s each, disturbance at '
        "{:g} s; the controller believes the plant's model with each of th1..th6 scaled by "
        '1 + U(-{:g}, {:g}) (seeds {}..{}), sensor noise on with a seed drawn per run. Error '
        'after the step = distance-error RMS from the disturbance onset to the end; '
        'diverged and refused runs count as infinite.'.format(
            result.params, result.runs, result.duration, result.onset, result.model_error,
            result.model_error, result.seed, result.seed + result.runs - 1), '',
        table(result), '', claim_text(result), '', '## Drawn model errors', '',
        model_error_table(result), '', '![error after the step](sweep.png)', ''])


def plot(result: SweepResult, path: Path) -> None:
    """
    Draw each mode's distribution of the error after the step (log scale).

    Box plot and the runs as points; the median and the 90th percentile marked, failures
    counted above each mode, the proposed controller's 90th percentile as a line.

    :param result: from :func:`run_sweep`
    :param path: PNG to write
    """
    pyplot, figure, (axis,) = new_figure()
    stats = result.statistics()
    colors = {'backstepping': 'tab:blue', 'inverse_dynamics': 'tab:orange',
              'adaptive_inverse_dynamics': 'tab:green', 'kinematic': 'tab:red'}
    finite_all = np.concatenate([e[np.isfinite(e)] for e in map(result.errors, result.modes)]
                                + [np.array([])])
    top = max(float(finite_all.max()) if len(finite_all) else 1.0, ERROR_FLOOR) * 2.0
    labels = []
    for position, mode in enumerate(result.modes, start=1):
        errors = result.errors(mode)
        finite = np.maximum(errors[np.isfinite(errors)], ERROR_FLOOR)
        color = colors.get(mode, 'tab:gray')
        if len(finite):
            axis.boxplot([finite], positions=[position], widths=0.5, showfliers=False,
                         medianprops={'color': 'none'}, whis=(0, 100))
            jitter = np.linspace(-0.15, 0.15, len(finite)) if len(finite) > 1 else [0.0]
            axis.scatter(position + np.asarray(jitter), finite, s=14, color=color, alpha=0.6,
                         zorder=3, label='runs' if position == 1 else None)
        s = stats[mode]
        for value, marker, label in ((s.median, '_', 'median'), (s.p90, 'v', '90th percentile')):
            shown = min(value, top) if math.isfinite(value) else top
            # Beside the box, hiding none of the runs.
            axis.scatter([position + 0.34], [shown], marker=marker, s=220 if marker == '_' else 60,
                         color='black', linewidths=2.5, zorder=4,
                         label=label if position == 1 else None)
        failures = []
        if s.diverged:
            failures.append('{} diverged'.format(s.diverged))
        if s.refused:
            failures.append('{} refused'.format(s.refused))
        if not math.isfinite(s.p90):
            failures.append('p90 = inf')
        if failures:
            axis.annotate(', '.join(failures), (position, top), textcoords='offset points',
                          xytext=(0, 6), ha='center', fontsize=8, color='tab:red')
        labels.append(textwrap.fill(MODE_NAMES.get(mode, mode), 18))
    claim = result.claim()
    if claim is not None and math.isfinite(claim['proposed_p90']):
        axis.axhline(claim['proposed_p90'], color='tab:blue', linestyle='--', linewidth=1.0,
                     label='proposed 90th percentile')
    axis.set_yscale('log')
    axis.set_ylim(top=top * 3.0)
    axis.set_xticks(range(1, len(result.modes) + 1))
    axis.set_xticklabels(labels, fontsize=8)
    axis.set_ylabel('distance error RMS after the step [m]')
    axis.set_title('Robustness sweep: {} runs, model error +-{:g} %, sensor noise on'.format(
        result.runs, 100.0 * result.model_error))
    axis.grid(True, which='both', axis='y', alpha=0.3)
    axis.legend(loc='upper left', fontsize=8, framealpha=0.9)
    save_figure(pyplot, figure, path)


def write_outputs(result: SweepResult, out: Path) -> None:
    """
    Write ``sweep.md``, ``sweep.json`` and ``sweep.png``.

    :param result: from :func:`run_sweep`
    :param out: folder (created)
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plot(result, out / 'sweep.png')
    (out / 'sweep.md').write_text(report_text(result), encoding='utf-8')
    with open(out / 'sweep.json', 'w', encoding='utf-8') as stream:
        json.dump(result.to_json(), stream, indent=2)
