"""
The batch simulator (issue #24): N draws at once, each equal to the scalar simulator's run.

The realistic scenario of test_sweep (encoders, latency, velocity noise, actuator limits, the
push at PUSH_AT) runs 32 s per draw. Equality is to the bit; the bound asserted is #24's
1e-9 m.
"""

from dataclasses import replace

import numpy as np
import pytest
from short_paper import paper_document, SHORT_RUN
from test_sweep import realistic_document

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import load_scenario
from wmr_backstepping.core.disturbance import WindDrag
from wmr_backstepping.core.dynamic import MODES
from wmr_backstepping.runtime import batch
from wmr_backstepping.runtime.plant import PlantDiverged
from wmr_backstepping.runtime.simulator import simulate
from wmr_backstepping.tools import sweep

#: #24's equality bound [m] (and the bound on every other recorded signal, in its unit).
EQUAL = 1e-9


def scenario_of(document, mode: str):
    """Return the document's scenario for one mode, SHORT_RUN long."""
    scenario = load_scenario(document)
    scenario.mode = mode
    scenario.duration = SHORT_RUN
    return scenario


def drawn(scenario, seed: int, runs: int, model_error: float = 0.2):
    """Return the sweep's draws for a scenario."""
    true = scenario.plant.robot.dynamics.as_tuple()
    return [sweep.draw_conditions(true, seed, run, model_error) for run in range(runs)]


def scalar_run(scenario, draw):
    """Run one draw in the scalar simulator, unchecked (as the batch is)."""
    return simulate(sweep.with_draw(scenario, draw), check_stability=False)


@pytest.fixture(scope='module')
def schedule():
    """Return the realistic scenario's schedule, shared by the modes."""
    return batch.Schedule.of(scenario_of(realistic_document(), 'backstepping'))


@pytest.mark.parametrize('mode', MODES)
def test_each_draw_equals_the_scalar_simulator(schedule, mode):
    """Two draws of each mode, noise and encoders on: every recorded signal, every instant."""
    scenario = scenario_of(realistic_document(), mode)
    draws = drawn(scenario, seed=5, runs=2)
    result = batch.simulate_batch(scenario, [d.believed for d in draws],
                                  [d.plant_seed for d in draws], record=True,
                                  schedule=schedule)
    assert list(result.status) == [batch.OK, batch.OK]
    for i, draw in enumerate(draws):
        scalar = scalar_run(scenario, draw)
        np.testing.assert_array_equal(result.times, scalar['t'])
        assert np.max(np.abs(result.distance_error(i) - scalar.distance_error)) <= EQUAL
        for name in batch.RECORDED:
            assert np.max(np.abs(result.signals[name][i] - scalar[name])) <= EQUAL, name
    # The draws differ from each other (their models and their noise).
    assert np.max(np.abs(result.signals['odom_u'][0] - result.signals['odom_u'][1])) > 1e-3
    if mode != 'kinematic':  # that mode ignores the model and the measured velocity
        assert np.max(np.abs(result.h[0] - result.h[1])) > 1e-5


def test_a_diverging_draw_stops_where_the_scalar_one_does():
    """The paper's gains behind the realistic latency, unchecked, no actuator limits."""
    document = realistic_document()
    document['/**/dynamic_controller']['ros__parameters'].update(
        k1=[120.0, 14.0], k2=[75.0, 2.0], gamma=[5.0, 5.0])
    scenario = scenario_of(document, 'backstepping')
    scenario.plant = replace(scenario.plant, max_linear=0.0, max_angular=0.0)
    draws = drawn(scenario, seed=1, runs=2, model_error=0.1)
    result = batch.simulate_batch(scenario, [d.believed for d in draws],
                                  [d.plant_seed for d in draws])
    for i, draw in enumerate(draws):
        with pytest.raises(PlantDiverged) as raised:
            scalar_run(scenario, draw)
        said = str(raised.value).split('t = ')[1].split(' s')[0]
        assert result.status[i] != batch.OK
        assert '{:.3f}'.format(result.failed_at[i]) == said
        assert result.message(i) == 'PlantDiverged: the {} diverged at t = {} s'.format(
            'model' if result.status[i] == batch.DIVERGED_STATE else 'measurement', said)


def test_the_sweep_gives_the_scalar_sweeps_outcomes_refusals_included():
    """Every outcome field equal, per mode and run, with the check refusing some draws."""
    document = realistic_document()
    document['/**/dynamic_controller']['ros__parameters'].update(gamma=[2.5, 2.5])
    options = {'runs': 3, 'seed': 3, 'model_error': 0.6, 'duration': SHORT_RUN, 'jobs': 1}
    scalar = sweep.run_sweep(document, simulator='scalar', **options)
    batched = sweep.run_sweep(document, simulator='batch', **options)
    assert (scalar.simulator, batched.simulator) == ('scalar', 'batch')
    assert batched.outcomes == scalar.outcomes
    statuses = [o.status for runs in batched.outcomes.values() for o in runs]
    assert statuses.count(sweep.REFUSED) >= 1 and statuses.count(sweep.OK) >= 8
    assert 'diverge at control_period' in next(
        o.message for o in batched.outcomes['backstepping'] if o.status == sweep.REFUSED)


def test_what_the_batch_does_not_step_is_refused_in_one_line(monkeypatch):
    document = paper_document()
    scenario = scenario_of(document, 'backstepping')
    windy = replace(scenario, plant=replace(scenario.plant, disturbance=WindDrag()))
    with pytest.raises(batch.BatchUnsupported, match='WindDrag depends on the state'):
        batch.Schedule.of(windy)
    with pytest.raises(batch.BatchUnsupported, match="not engine 'mujoco'"):
        batch.Schedule.of(replace(scenario, engine='mujoco'))
    assert 'WindDrag' in sweep.batch_refusal(windy)
    assert sweep.batch_refusal(scenario) == ''
    monkeypatch.setattr(batch, 'numba', None)
    with pytest.raises(batch.BatchUnsupported, match='pip install numba'):
        batch.simulate_batch(scenario, [scenario.controller_robot.dynamics.as_tuple()], [0])
    assert sweep.batch_refusal(scenario) == 'the batch simulator needs numba: pip install numba'
    # Asked for the batch, the sweep says why not; on auto it runs one draw at a time.
    with pytest.raises(ConfigError, match='pip install numba'):
        sweep.run_sweep(realistic_document(), runs=1, duration=SHORT_RUN, simulator='batch')
