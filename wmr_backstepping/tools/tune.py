"""
Tune the loop gains against model error: ``tune FILE [--draws D] [--budget B] [--seed S]``.

Searches the backstepping mode's gains (k1, k2, gamma of the dynamic controller and, unless
``--gains dynamic``, kx, ky of the kinematic one) that minimise the 90th percentile of the
distance-error RMS after the step over a robustness sweep of the scenario
(:mod:`wmr_backstepping.tools.sweep`: D draws of model error and sensor noise, the same
draws for every candidate, so that candidates are compared on identical conditions).

- The optimizer is scipy.optimize's Nelder-Mead over the gains' logarithms (gains are
  positive and act by ratio), from the file's gains, within a factor of ten of them
  (``--range``), with the evaluations capped at the budget; it is deterministic, so the
  seed (the sweep's) fixes the whole search. A simplex is n + 1 evaluations of n gains;
  a budget that cannot take one step beyond it, or fewer than 10 draws (whose 90th
  percentile is their worst), is refused: either would say nothing.
- Only gains the start-up gain/rate check accepts are candidates: the check
  (:func:`~wmr_backstepping.runtime.simulator.check_scenario`, the dynamic controller's) runs
  on the nominal model first, and a refused candidate costs infinity without being swept.
  Drawn models the check refuses count as failures in the percentile, as in the sweep.
- Each candidate's gains are rounded to 4 significant digits before they are evaluated, so
  that the file written holds exactly the gains judged.

Prints a progress bar on stderr, then the sweep table (every mode) before and after on the
same draws, and writes the scenario file (``--out``, default ``results/tune/NAME_tuned.yaml``):
the input file with the tuned gains set in place and a comment at the top saying how they
were found. ``--scheduler ADDRESS`` runs the sweeps on a Dask cluster, ``--jobs J`` on J
local processes. Exit status 0 when the tuned p90 is no worse than the file's, 2 for a
refused file or budget.
"""

import argparse
import datetime
import math
from pathlib import Path
import re
import sys
import textwrap
import time
from typing import Any, Dict, List, Mapping, Optional, Sequence, TextIO, Tuple

import numpy as np

from wmr_backstepping.config.parameters import ConfigError, names_node
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.tools import sweep

#: Draws below which a 90th percentile is the worst draw.
MIN_DRAWS = 10

#: The gains tuned: (node, parameter, the scenario's value).
DYNAMIC_GAINS = (('dynamic_controller', 'k1', lambda s: s.dynamic.k1),
                 ('dynamic_controller', 'k2', lambda s: s.dynamic.k2),
                 ('dynamic_controller', 'gamma', lambda s: s.dynamic.gamma))
KINEMATIC_GAINS = (('kinematic_controller', 'kx', lambda s: (s.kinematic.kx,)),
                   ('kinematic_controller', 'ky', lambda s: (s.kinematic.ky,)))

#: Significant digits of the gains evaluated and written.
DIGITS = 4


def rounded(value: float) -> float:
    """Return a positive value rounded to :data:`DIGITS` significant digits."""
    return float('{:.{}g}'.format(value, DIGITS))


class BudgetSpent(Exception):
    """The search asked for one evaluation more than its budget."""


class Tuning:
    """
    The search's objective: the p90 of a gain vector over the sweep, every call counted.

    :param document: the parameter file, parsed
    :param names: the gains, as (node, parameter, index) per element of the vector
    :param draws: sweep runs per candidate
    :param seed: the sweep's seed
    :param model_error: largest relative model error per parameter
    :param workers: where the sweeps run
    :param budget: evaluations allowed
    :param progress: where the progress bar goes (None: nowhere)
    """

    def __init__(self, document: Mapping[str, Any], names: Sequence[Tuple[str, str, int]],
                 draws: int, seed: int, model_error: float, workers: sweep.Workers,
                 budget: int, progress: Optional[TextIO]) -> None:
        self.document = document
        self.names = list(names)
        self.draws = draws
        self.seed = seed
        self.model_error = model_error
        self.workers = workers
        self.budget = budget
        self.progress = progress
        self.evaluations = 0
        self.refused = 0
        self.best = (math.inf, None)  # (p90, gains)
        self._seen: Dict[str, float] = {}  # the rounded gains -> p90
        self.started = time.perf_counter()

    def gains(self, x: np.ndarray) -> Dict[Tuple[str, str], List[float]]:
        """Return the parameter values of a point of the search (log gains), rounded."""
        values: Dict[Tuple[str, str], List[float]] = {}
        for (node, name, _), value in zip(self.names, x):
            values.setdefault((node, name), []).append(rounded(math.exp(value)))
        return values

    def __call__(self, x: np.ndarray) -> float:
        """Return the p90 [m] of the point's gains (inf when the check refuses them)."""
        gains = self.gains(x)
        key = repr(sorted(gains.items()))
        if key in self._seen:  # a point whose rounded gains were judged already
            return self._seen[key]
        if self.evaluations >= self.budget:
            raise BudgetSpent()
        self.evaluations += 1
        try:
            result = sweep.run_sweep(with_gains(self.document, gains), runs=self.draws,
                                     seed=self.seed, model_error=self.model_error,
                                     modes=(sweep.PROPOSED,), workers=self.workers)
            p90 = result.statistics()[sweep.PROPOSED].p90
        except ValueError:  # the nominal model's check refuses the gains: no candidate
            self.refused += 1
            p90 = math.inf
        self._seen[key] = p90
        if p90 < self.best[0]:
            self.best = (p90, gains)
        self._show()
        return p90

    def _show(self) -> None:
        if self.progress is None:
            return
        width = 30
        done = min(width, int(round(width * self.evaluations / self.budget)))
        best = self.best[0]
        line = 'tune: [{}{}] {}/{} evaluations, {} refused, best p90 {}, {:.0f} s'.format(
            '#' * done, '.' * (width - done), self.evaluations, self.budget, self.refused,
            '{:.4g} mm'.format(1e3 * best) if math.isfinite(best) else 'none yet',
            time.perf_counter() - self.started)
        tty = getattr(self.progress, 'isatty', lambda: False)()
        self.progress.write(('\r' + line) if tty else line + '\n')
        if tty and self.evaluations >= self.budget:
            self.progress.write('\n')
        self.progress.flush()


def with_gains(document: Mapping[str, Any],
               gains: Mapping[Tuple[str, str], Sequence[float]]) -> Dict[str, Any]:
    """
    Return a parameter document with gains set on their nodes' sections.

    :param document: the parsed parameter file
    :param gains: (node, parameter) -> values (one value: a scalar parameter)
    :returns: a new document
    """
    result = {section: dict(content or {}) for section, content in document.items()}
    for (node, name), values in gains.items():
        section = _section(result, node)
        parameters = dict(result[section].get('ros__parameters') or {})
        parameters[name] = list(values) if len(values) > 1 else values[0]
        result[section]['ros__parameters'] = parameters
    return result


def _section(document: Mapping[str, Any], node: str) -> str:
    """Return the key of a node's last section (it overrides the others), added when none."""
    own = [section for section in document if names_node(str(section), node)]
    if own:
        return own[-1]
    key = '/**/{}'.format(node)
    document[key] = {'ros__parameters': {}}
    return key


def write_tuned(source_text: str, gains: Mapping[Tuple[str, str], Sequence[float]],
                comment: str) -> str:
    """
    Return a parameter file's text with the gains set in place and a comment on top.

    The lines of the gains are rewritten where they are (their own comments kept); a gain
    the file leaves to its default gets a line after its node's ``ros__parameters:``, and
    a node without a section gets one at the end. Everything else stays as written.

    :param source_text: the file's text
    :param gains: (node, parameter) -> values
    :param comment: the comment, without ``#``
    :returns: the new text
    """
    lines = source_text.splitlines()
    for (node, name), values in gains.items():
        text = '[{}]'.format(', '.join(repr(value) for value in values)) if len(values) > 1 \
            else repr(values[0])
        start, end = _node_lines(lines, node)
        if start is None:
            lines += ['', '/**/{}:'.format(node), '  ros__parameters:',
                      '    {}: {}'.format(name, text)]
            continue
        pattern = re.compile(r'^(\s+){}:\s*([^#]*?)(\s*#.*)?$'.format(re.escape(name)))
        for i in range(start, end):
            match = pattern.match(lines[i])
            if match:
                lines[i] = '{}{}: {}{}'.format(match.group(1), name, text, match.group(3) or '')
                break
        else:
            at = next(i for i in range(start, end) if lines[i].strip() == 'ros__parameters:')
            indent = re.match(r'^(\s*)', lines[at]).group(1) + '  '
            lines.insert(at + 1, '{}{}: {}'.format(indent, name, text))
    header = ['# ' + line if line else '#' for line in comment.splitlines()]
    return '\n'.join(header + [''] + lines) + '\n'


def _node_lines(lines: Sequence[str], node: str) -> Tuple[Optional[int], int]:
    """Return the line range of a node's last section (None when it has none)."""
    start, end = None, len(lines)
    for i, line in enumerate(lines):
        if not line or line[0] in ' #':
            continue
        if start is not None and end == len(lines):
            end = i
        if names_node(line.split(':')[0].strip().strip('\'"'), node):
            start, end = i + 1, len(lines)
    return start, end


def tune(params: Any, draws: int = 100, budget: int = 40, seed: int = 0,
         model_error: float = sweep.DEFAULT_MODEL_ERROR, kinematic: bool = True,
         factor: float = 10.0, jobs: int = 1, scheduler: Optional[str] = None,
         progress: Optional[TextIO] = None) -> Dict[str, Any]:
    """
    Search the gains; return what it found (nothing is written).

    :param params: parameter file (path or name in ``config/``)
    :param draws: sweep runs per candidate, >= :data:`MIN_DRAWS`
    :param budget: evaluations of the objective, enough for one step beyond the simplex
    :param seed: the sweep's seed
    :param model_error: largest relative model error per parameter
    :param kinematic: tune kx and ky too
    :param factor: how far from the file's gains the search goes (a factor each way), > 1
    :param jobs: local worker processes
    :param scheduler: a Dask scheduler's address
    :param progress: where the progress bar goes
    :returns: ``before`` and ``after`` (sweeps of every mode on the same draws), ``gains``
        (the tuned values), ``initial`` (the file's), ``evaluations``, ``refused``,
        ``document`` (the tuned parameter document)
    :raises ConfigError: a refused file, budget or setting
    :raises ValueError: the check refuses the file's own gains
    """
    from scipy.optimize import minimize

    if draws < MIN_DRAWS:
        raise ConfigError('{} draws: a 90th percentile needs at least {} (below, it is the '
                          'worst draw)'.format(draws, MIN_DRAWS))
    if not factor > 1.0:
        raise ConfigError('the search range factor must be > 1 (got {!r})'.format(factor))
    document = read_parameter_file(params) if not isinstance(params, Mapping) else \
        dict(params)
    scenario = load_scenario(document)
    chosen = DYNAMIC_GAINS + (KINEMATIC_GAINS if kinematic else ())
    names, x0 = [], []
    for node, name, value_of in chosen:
        for index, value in enumerate(value_of(scenario)):
            names.append((node, name, index))
            x0.append(math.log(value))
    if budget < len(names) + 2:
        raise ConfigError(
            'a budget of {} evaluations says nothing: the search of {} gains evaluates {} '
            'points before its first step; give --budget {} or more'.format(
                budget, len(names), len(names) + 1, len(names) + 2))
    x0 = np.array(x0)
    span = math.log(factor)
    with sweep.Workers(jobs, scheduler) as workers:
        objective = Tuning(document, names, draws, seed, model_error, workers, budget,
                           progress)
        initial = objective.gains(x0)
        if not math.isfinite(objective(x0)) and objective.refused:
            raise ValueError("the file's own gains are refused by the start-up check: fix "
                             'them first (simulate {} says why)'.format(params))
        simplex = [x0] + [x0 + math.log(1.5) * np.eye(len(x0))[i] for i in range(len(x0))]
        try:
            minimize(objective, x0, method='Nelder-Mead',
                     bounds=[(value - span, value + span) for value in x0],
                     options={'maxfev': 20 * budget, 'initial_simplex': np.array(simplex),
                              'xatol': 1e-3, 'fatol': 0.0})
        except BudgetSpent:
            pass
        _, best = objective.best
        best = best if best is not None else initial
        tuned = with_gains(document, best)
        modes = sweep.MODES
        before = sweep.run_sweep(with_gains(document, initial), runs=draws, seed=seed,
                                 model_error=model_error, modes=modes, workers=workers)
        after = sweep.run_sweep(tuned, runs=draws, seed=seed, model_error=model_error,
                                modes=modes, workers=workers)
    return {'before': before, 'after': after, 'gains': best, 'initial': initial,
            'evaluations': objective.evaluations, 'refused': objective.refused,
            'document': tuned, 'names': names}


def _label(gains: Mapping[Tuple[str, str], Sequence[float]]) -> str:
    return ', '.join('{} {}'.format(name, list(values) if len(values) > 1 else values[0])
                     for (_, name), values in gains.items())


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when the tuned p90 is no worse than the file's, 1 when worse (it never is:
        the file's gains are a candidate), 2 for a refused file or setting
    """
    parser = argparse.ArgumentParser(prog='tune', description=__doc__.split('\n\n')[0])
    parser.add_argument('params', help='parameter file (path or name in config/)')
    parser.add_argument('--draws', type=int, default=100,
                        help='sweep runs per candidate (default 100, at least 10)')
    parser.add_argument('--budget', type=int, default=40,
                        help='evaluations of the objective (default 40)')
    parser.add_argument('--seed', type=int, default=0, help="the sweep's seed (default 0)")
    parser.add_argument('--model-error', type=float, default=sweep.DEFAULT_MODEL_ERROR,
                        help='largest relative error per model parameter (default 0.2)')
    parser.add_argument('--gains', choices=('all', 'dynamic'), default='all',
                        help='all: k1, k2, gamma, kx, ky (default); dynamic: k1, k2, gamma')
    parser.add_argument('--range', type=float, default=10.0, dest='factor',
                        help="how far from the file's gains to search, a factor each way "
                        '(default 10)')
    parser.add_argument('--jobs', type=int, help='local worker processes (default: the '
                        'cores, at most 2)')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='run the sweeps on this Dask scheduler (tcp://host:8786)')
    parser.add_argument('--out', help='scenario file to write (default '
                        'results/tune/NAME_tuned.yaml)')
    options = parser.parse_args(args)
    started = time.perf_counter()
    try:
        found = tune(options.params, options.draws, options.budget, options.seed,
                     options.model_error, options.gains == 'all', options.factor,
                     sweep.default_jobs() if options.jobs is None else options.jobs,
                     options.scheduler, sys.stderr)
    except (ConfigError, ValueError) as exc:
        print('tune: error: {}'.format(exc), file=sys.stderr)
        return 2
    before, after = found['before'], found['after']
    p90 = {name: result.statistics()[sweep.PROPOSED].p90
           for name, result in (('before', before), ('after', after))}
    path = Path(options.params)
    source = path if path.exists() else Path(find_config(options.params))
    out = Path(options.out or Path('results') / 'tune' / '{}_tuned.yaml'.format(source.stem))
    command = ' '.join(['tune', options.params] + [
        '--{} {}'.format(flag, value) for flag, value in (
            ('draws', options.draws), ('budget', options.budget), ('seed', options.seed),
            ('model-error', options.model_error), ('gains', options.gains),
            ('range', options.factor))])
    comment = (
        'Gains tuned on {date} by `{command}`: scipy.optimize Nelder-Mead over the logarithms '
        "of {names}, from the file's gains ({initial}), minimising the 90th percentile of "
        "the backstepping mode's distance-error RMS after the step over {draws} draws of "
        'model error +-{error:g} % and sensor noise (sweep seeds {seed}..{last}); only gains '
        'the start-up gain/rate check accepts were candidates ({refused} of {evaluations} '
        'refused). p90 {before} -> {after}.').format(
            date=datetime.date.today().isoformat(), command=command,
            names=', '.join(sorted({name for _, name, _ in found['names']},
                                   key=[n for _, n, _ in found['names']].index)),
            initial=_label(found['initial']), draws=options.draws,
            error=100.0 * options.model_error, seed=options.seed,
            last=options.seed + options.draws - 1, refused=found['refused'],
            evaluations=found['evaluations'], before=_mm(p90['before']),
            after=_mm(p90['after']))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(write_tuned(source.read_text(encoding='utf-8'), found['gains'],
                               textwrap.fill(comment, 90)), encoding='utf-8')
    print('Before ({}):'.format(_label(found['initial'])))
    print(sweep.table(before))
    print()
    print('After ({}):'.format(_label(found['gains'])))
    print(sweep.table(after))
    print()
    print('p90 of the proposed controller {} -> {}; {} evaluations ({} refused by the check) '
          'in {:.0f} s on {}; wrote {}'.format(
              _mm(p90['before']), _mm(p90['after']), found['evaluations'], found['refused'],
              time.perf_counter() - started, after.workers, out))
    return 0 if p90['after'] <= p90['before'] else 1


def _mm(value: float) -> str:
    return '{:.4g} mm'.format(1e3 * value) if math.isfinite(value) else 'inf'


if __name__ == '__main__':
    sys.exit(main())
