"""
Tuning against model error, and sweeps and tuning on a Dask cluster (issue #24).

One tuning of the shipped realistic scenario (10 draws of 100 s, the smallest budget that
takes a step beyond the simplex of 8 gains) is shared by the tests; the cluster is a Dask
scheduler with two worker processes on loopback, started here and stopped at the end.
"""

import contextlib
import io
import json
import math
from pathlib import Path

import pytest

from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.core.dynamic import MODES
from wmr_backstepping.runtime.simulator import check_scenario
from wmr_backstepping.tools import compare, sweep, tune
import yaml

SHIPPED = 'paper_circle_realistic.yaml'
DRAWS = 10
BUDGET = 11  # 8 gains: a simplex of 9 points, then one step


def run(main, args):
    """Run a command line; return (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(args)
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope='module')
def tuned(tmp_path_factory):
    """Tune the shipped realistic file in this process; return (status, out, err, file)."""
    path = tmp_path_factory.mktemp('tune') / 'tuned.yaml'
    status, out, err = run(tune.main, [SHIPPED, '--draws', str(DRAWS), '--budget',
                                       str(BUDGET), '--seed', '3', '--jobs', '1',
                                       '--out', str(path)])
    return status, out, err, path


def p90_of(params, **options):
    """Return the proposed mode's p90 over the tuning's draws."""
    result = sweep.run_sweep(params, runs=DRAWS, seed=3, modes=(sweep.PROPOSED,), jobs=1,
                             **options)
    return result.statistics()[sweep.PROPOSED].p90


def test_tuning_is_no_worse_than_the_shipped_gains_and_writes_what_it_judged(tuned):
    status, out, err, path = tuned
    assert status == 0, err
    shipped = p90_of(SHIPPED)
    written = p90_of(path)  # the file as written, swept again
    assert written <= shipped
    # What it printed is what the file gives.
    assert 'p90 of the proposed controller {:.4g} mm -> {:.4g} mm'.format(
        1e3 * shipped, 1e3 * written) in out
    for heading in ('Before (k1 [20.0, 10.0], k2 [20.0, 10.0], gamma [2.0, 2.0], kx 1.0, '
                    'ky 1.0):', 'After ('):
        assert heading in out
    for mode in MODES:
        assert out.count('| {} | {} |'.format(compare.MODE_NAMES[mode], DRAWS)) == 2, mode
    # The start-up check accepts the gains written, with the believed model of the file.
    scenario = load_scenario(read_parameter_file(path))
    assert math.isfinite(check_scenario(scenario))
    # The progress bar went to stderr, one line per evaluation (not a terminal).
    bars = [line for line in err.splitlines() if line.startswith('tune: [')]
    assert len(bars) == BUDGET and bars[-1].startswith('tune: [' + '#' * 30 + '] 11/11')


def test_the_written_file_is_the_input_with_its_gains_set_and_says_how(tuned):
    _, _, _, path = tuned
    text = path.read_text(encoding='utf-8')
    source = Path(find_config(SHIPPED)).read_text(encoding='utf-8').splitlines()
    lines = text.splitlines()
    header = lines[:lines.index('')]
    assert all(line.startswith('# ') for line in header)
    comment = ' '.join(line[2:] for line in header)
    assert comment.startswith('Gains tuned on ') and 'Nelder-Mead' in comment
    assert '{} draws'.format(DRAWS) in comment and 'sweep seeds 3..12' in comment
    body = lines[lines.index('') + 1:]
    assert len(body) == len(source)
    changed = [(old, new) for old, new in zip(source, body) if old != new]
    assert changed, 'no gain changed'
    for old, new in changed:  # only gain lines, their comments kept
        name = old.split(':')[0].strip()
        assert name in ('k1', 'k2', 'gamma', 'kx', 'ky') and new.split(':')[0] == \
            old.split(':')[0], (old, new)
        assert ('#' in old) == ('#' in new)
    written = yaml.safe_load(text)
    document = yaml.safe_load('\n'.join(source))
    for section in document:
        for key, value in document[section]['ros__parameters'].items():
            if key not in ('k1', 'k2', 'gamma', 'kx', 'ky'):
                assert written[section]['ros__parameters'][key] == value, key


@pytest.mark.parametrize('args,said', [
    (['--budget', '9'], 'give --budget 10 or more'),
    (['--gains', 'dynamic', '--budget', '7'], 'give --budget 8 or more'),
    (['--draws', '9'], 'at least 10'),
])
def test_a_budget_too_small_to_say_anything_is_refused(args, said):
    status, out, err = run(tune.main, [SHIPPED, '--jobs', '1', *args])
    assert status == 2 and out == ''
    assert err.count('\n') == 1 and err.startswith('tune: error: ') and said in err, err


def test_gains_the_check_refuses_are_no_candidates():
    document = read_parameter_file(SHIPPED)
    names = [('dynamic_controller', 'gamma', 0), ('dynamic_controller', 'gamma', 1)]
    with sweep.Workers(1) as workers:
        objective = tune.Tuning(document, names, DRAWS, 0, 0.2, workers, 3, None)
        assert objective([math.log(50.0), math.log(50.0)]) == math.inf
        assert (objective.evaluations, objective.refused) == (1, 1)
        accepted = objective([math.log(2.0), math.log(2.0)])  # the file's own gamma
        assert math.isfinite(accepted) and objective.best[0] == accepted
        objective([math.log(2.00001), math.log(2.0)])  # the same gains once rounded
        assert objective.evaluations == 2
        objective([math.log(3.0), math.log(3.0)])
        with pytest.raises(tune.BudgetSpent):
            objective([math.log(1.5), math.log(1.5)])


@pytest.fixture(scope='module')
def cluster():
    """Return the address of a Dask scheduler with two worker processes on loopback."""
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as local:
        yield local.scheduler_address


def test_the_sweep_on_a_cluster_equals_the_single_process_one(cluster, tmp_path):
    status, out, err = run(compare.main, ['--sweep', '6', '--scheduler', cluster,
                                          '--out', str(tmp_path)])
    assert status == 0, err
    assert 'on Dask scheduler {} (2 worker threads), batch simulator'.format(cluster) in out
    report = json.loads((tmp_path / 'sweep.json').read_text(encoding='utf-8'))
    alone = sweep.run_sweep(SHIPPED, runs=6, jobs=1)
    assert report['jobs'] == 2 and report['simulator'] == 'batch'
    for mode in MODES:
        assert [(o['status'], o['rms_after'], o['max_after'], o['final_error'])
                for o in report['outcomes'][mode]] == [
            (o.status, o.rms_after, o.max_after, o.final_error)
            for o in alone.outcomes[mode]], mode


def test_tuning_on_a_cluster_finds_what_one_process_finds(cluster, tuned, tmp_path):
    path = tmp_path / 'tuned.yaml'
    status, out, err = run(tune.main, [SHIPPED, '--draws', str(DRAWS), '--budget',
                                       str(BUDGET), '--seed', '3', '--scheduler', cluster,
                                       '--out', str(path)])
    assert status == 0, err
    assert 'on Dask scheduler {}'.format(cluster) in out
    strip = [line for line in path.read_text(encoding='utf-8').splitlines()
             if not line.startswith('#')]
    alone = [line for line in tuned[3].read_text(encoding='utf-8').splitlines()
             if not line.startswith('#')]
    assert strip == alone  # the same gains, everything else the same


def test_an_unreachable_scheduler_is_one_line():
    status, out, err = run(compare.main, ['--sweep', '2', '--scheduler', 'tcp://127.0.0.1:9'])
    assert status == 2 and err.startswith('compare: error: cannot reach the Dask scheduler')
    assert err.count('\n') == 1, err
