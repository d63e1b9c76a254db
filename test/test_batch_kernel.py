"""The batch kernel of issue 13 against the one before it: same equations, fewer sub-steps.

Reference: RK4 with 4 sub-steps a minute, the integration before issue 13. The kept baseline
``advance_v1`` is compared with today's step at 4 sub-steps (the same equations, reorganised in
SIMD blocks, tanh by arithmetic); then today's default (``DEFAULT_SUBSTEPS``) is held to
<= 0.1 mg/dL of the v1 kernel at 4 sub-steps and of today's step at 4 on the validation
scenarios, and 16 sub-steps give the error estimate of both against a finer solve. The
blocks: patients of both exercise models mixed in one batch, in a number that does not fill
the last block, each get what stepping them alone through the session's :func:`advance` gives.
"""

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from t1d_common.records import Bout, Dose, Meal
from virtual_patient.model import (
    _CLAMPED, advance, advance_v1, DEFAULT_SUBSTEPS, fast_tanh, initial_state, LANES,
    parameter_matrix, plasma_glucose_mgdl, S, simulate_batch, simulate_batch_v1)
from virtual_patient.params import get_patient, patient_names
from virtual_patient.sensor import CGM, SensorParams
from virtual_patient.simulator import build_inputs, model_name, Scenario, simulate

REFERENCE = Path(__file__).parent / 'data' / 'simglucose_reference'
ALL = patient_names('all')
#: Three meals with boluses at adult#001's ratio (children go low) and a 45-min bout: the
#: benchmark day of bench/bench_simulator.py.
DAY = dict(minutes=1440, meals=(Meal(420, 50.0), Meal(720, 70.0), Meal(1080, 60.0)),
           boluses=(Dose(420, 5.0), Dose(720, 7.0), Dose(1080, 6.0)),
           bouts=(Bout(960.0, 45.0, 50.0),))
#: Every input kind at once (test_core's session scenario): a 10-min meal, bolus, exercise,
#: glucagon and dextrose.
MIXED = dict(minutes=300, meals=(Meal(100, 60.0, 10),), boluses=(Dose(95, 4.0),),
             bouts=(Bout(30.0, 40.0, 45.0),), glucagon=(Dose(200, 100.0),),
             dextrose=(Meal(150, 15.0, 1),))
#: The paper's session, fasting: +52 bpm for 45 min.
SESSION = dict(minutes=300, bouts=(Bout(60.0, 45.0, 52.0),))


def _reference_cases():
    cases = json.loads((REFERENCE / 'scenarios.json').read_text())['scenarios']
    return [(c['id'], [c['patient']], dict(
        minutes=c['minutes'], meals=tuple(Meal(int(t), g, int(d)) for t, g, d in c['meals']),
        boluses=tuple(Dose(int(t), u) for t, u in c['boluses']),
        basal_u_per_h=c['basal_u_per_h'])) for c in cases]


CASES = _reference_cases() + [('day', ALL, DAY), ('mixed', ALL, MIXED),
                              ('session', ALL, SESSION)]


@pytest.mark.parametrize('model', ['bench', 'paper'])
def test_the_step_at_4_substeps_is_the_v1_integration(model):
    """Today's in-place step and the kept v1 kernel give the same states, minute by minute."""
    patient = get_patient('child#003')
    u, _, _ = build_inputs(patient, Scenario(exercise_model=model, **MIXED))
    p = parameter_matrix([patient], model)[0]
    x = x1 = initial_state(patient)
    worst = 0.0
    for t in range(len(u) - 1):
        x, sat = advance(x, p, u[t], 1.0, 4)
        x1, sat1 = advance_v1(x1, p, u[t], 1.0, 4)
        assert sat == sat1
        worst = max(worst, float(np.max(np.abs(x - x1))))
    assert worst < 1e-9
    assert np.ptp(u[:, 2]) > 0  # the heart rate moved: the exercise signals were exercised


def test_fast_tanh_is_tanh_to_rounding_and_exactly_one_in_saturation():
    """Gastric emptying's arithmetic tanh: <= 1e-15 from tanh, +-1 past 19.1, NaN kept."""
    x = np.concatenate([np.linspace(-40.0, 40.0, 20001), [-1e-300, 0.0, 1e-12, 19.1, 250.0]])
    got = np.array([fast_tanh(v) for v in x])
    assert np.max(np.abs(got - np.tanh(x))) <= 1e-15
    small = (np.abs(x) < 1.0) & (x != 0.0)
    assert np.max(np.abs(got[small] / np.tanh(x[small]) - 1.0)) <= 2e-15  # relative near 0
    assert np.all(got[np.abs(x) >= 19.1] == np.sign(x[np.abs(x) >= 19.1]))
    assert fast_tanh(0.0) == 0.0
    assert math.isnan(fast_tanh(math.nan))


def test_mixed_models_in_partial_blocks_equal_each_patient_stepped_alone():
    """Bench and paper patients interleaved, 2 LANES + 3 of them: every row is advance()'s."""
    scenario = Scenario(exercise_model='bench', **MIXED)
    names = [ALL[i % len(ALL)] for i in range(2 * LANES + 3)]
    patients = [get_patient(n) for n in names]
    models = ['paper' if k % 3 == 1 else 'bench' for k in range(len(names))]
    params = np.stack([parameter_matrix([p], m)[0] for p, m in zip(patients, models)])
    inputs = np.stack([build_inputs(p, scenario)[0] for p in patients])[:, :200]
    x0 = np.stack([initial_state(p) for p in patients])
    states, saturated = simulate_batch(x0, params, np.ascontiguousarray(inputs[:, :-1]),
                                       DEFAULT_SUBSTEPS)
    for k in range(len(names)):
        x = x0[k]
        sat = 0.0
        for t in range(inputs.shape[1] - 1):
            x, s = advance(x, params[k], inputs[k, t], 1.0, DEFAULT_SUBSTEPS)
            sat += s
            np.testing.assert_array_equal(states[k, t + 1], x, err_msg=f'{names[k]} t={t}')
        assert saturated[k] == sat
    assert len(set(models)) == 2 and len(names) % LANES
    assert np.ptp(inputs[:, :, 2]) > 0 and np.ptp(plasma_glucose_mgdl(
        states, params[:, None, :])) > 10  # exercise and glucose moved in these 200 minutes


def test_glucose_only_run_and_shared_inputs_give_the_full_run_s_glucose():
    """``full_states=False`` (the kernel records Gp and Gs, inputs read through a row index)."""
    scenario = Scenario(exercise_model='bench', **MIXED)
    names = [ALL[i % 7] for i in range(LANES + 5)]
    full = simulate(names, scenario, sensor_noise=False)
    lean = simulate(names, scenario, sensor_noise=False, full_states=False)
    assert lean.states.shape == full.states.shape[:2] + (0,)
    assert full.states.shape[2] == len(S)
    for attr in ('bg_mgdl', 'cgm_mgdl', 'hr_bpm', 'insulin_u_per_h', 'km0_saturated_min'):
        np.testing.assert_array_equal(getattr(lean, attr), getattr(full, attr), err_msg=attr)
    with pytest.raises(ValueError, match='full_states'):
        lean.write_csv(io.StringIO())
    patient = get_patient(names[0])
    inputs = build_inputs(patient, scenario)[0][None, :-1]
    x0 = np.stack([initial_state(patient)] * 3)
    params = parameter_matrix([patient] * 3)
    shared, _ = simulate_batch(x0, params, np.ascontiguousarray(inputs), DEFAULT_SUBSTEPS,
                               record=(S.GS, S.GP), input_rows=np.zeros(3, int))
    np.testing.assert_array_equal(shared[:, :, 1], full.states[[0] * 3, :, S.GP])
    np.testing.assert_array_equal(shared[:, :, 0], full.states[[0] * 3, :, S.GS])
    with pytest.raises(ValueError, match='input_rows'):
        simulate_batch(x0, params, np.ascontiguousarray(inputs), 1, input_rows=np.ones(3, int))
    with pytest.raises(ValueError, match='record'):
        simulate_batch(x0, params, np.ascontiguousarray(inputs), 1, record=(S.GP, len(S)),
                       input_rows=np.zeros(3, int))


@pytest.mark.parametrize('model', ['bench', 'paper'])
@pytest.mark.parametrize('case', CASES, ids=lambda c: c[0])
def test_default_substeps_stay_within_0p1_mgdl_of_4(case, model):
    """Max |BG(RK4-DEFAULT) - BG(RK4-4)| <= 0.1 mg/dL; against RK4-16 neither is further off."""
    _, names, kwargs = case
    scenario = Scenario(exercise_model=model, **kwargs)
    bg = {n: simulate(names, scenario, sensor_noise=False, n_sub=n).bg_mgdl
          for n in sorted({DEFAULT_SUBSTEPS, 4, 16})}
    assert DEFAULT_SUBSTEPS < 4
    assert np.ptp(bg[4]) > 10  # glucose moves: agreement is not trivial
    assert np.max(np.abs(bg[DEFAULT_SUBSTEPS] - bg[4])) <= 0.1
    # Error estimate: 16 sub-steps stand in for the exact solution.
    assert np.max(np.abs(bg[DEFAULT_SUBSTEPS] - bg[16])) <= 0.1
    assert np.max(np.abs(bg[4] - bg[16])) <= 0.05


def _v1_bg(names, scenario, n_sub):
    """Return plasma glucose (n, M + 1) mg/dL of the kept v1 kernel (before issue 13)."""
    patients = [get_patient(n) for n in names]
    inputs = np.stack([build_inputs(p, scenario)[0] for p in patients])
    params = parameter_matrix(patients, model_name(scenario))
    states, _ = simulate_batch_v1(np.stack([initial_state(p) for p in patients]), params,
                                  np.ascontiguousarray(inputs[:, :-1]), n_sub)
    return plasma_glucose_mgdl(states, params[:, None, :])


@pytest.mark.parametrize('model', ['bench', 'paper'])
@pytest.mark.parametrize('case', CASES, ids=lambda c: c[0])
def test_default_substeps_stay_within_0p1_mgdl_of_the_v1_rk4_4_integration(case, model):
    """Max |BG(today, DEFAULT_SUBSTEPS) - BG(v1 kernel, RK4-4)| <= 0.1 mg/dL: issue 13's bound."""
    _, names, kwargs = case
    scenario = Scenario(exercise_model=model, **kwargs)
    reference = _v1_bg(names, scenario, 4)
    ours = simulate(names, scenario, sensor_noise=False).bg_mgdl
    assert np.ptp(reference) > 10  # glucose moves: agreement is not trivial
    assert np.max(np.abs(ours - reference)) <= 0.1


def test_empty_compartments_stay_at_zero_instead_of_a_step_size_floor():
    """Children on adult boluses reach 0 mg/dL: the step keeps them at 0, not below.

    Without the clamp at the end of a sub-step (the v1 kernel), one sub-step a minute leaves
    plasma glucose at a floor of about -0.16 mg/dL; four, about -0.04.
    """
    names = ['child#003', 'child#006', 'child#004']
    scenario = Scenario(exercise_model='paper', **DAY)
    assert np.min(_v1_bg(names, scenario, 1)) < -0.1  # the floor this test guards against
    result = simulate(names, scenario, sensor_noise=False)
    assert np.mean(result.bg_mgdl < 1.0) > 0.05  # they do reach 0, for over an hour each
    assert np.min(result.states[:, :, list(_CLAMPED)]) >= 0.0
    assert np.min(result.bg_mgdl) == 0.0
    assert np.all(result.states[:, :, S.GP] >= 0.0)


def test_repeated_patients_are_simulated_once_each_and_placed_in_order():
    """A batch that repeats patients returns, row for row, what separate runs return."""
    scenario = Scenario(exercise_model='bench', **MIXED)
    names = ['adult#002', 'child#001', 'adult#002', 'adult#002', 'child#001']
    batch = simulate(names, scenario, sensor_noise=True, seed=3)
    for k, name in enumerate(names):
        alone = simulate([name], scenario, sensor_noise=True, seed=3)
        np.testing.assert_array_equal(batch.states[k], alone.states[0])
        np.testing.assert_array_equal(batch.cgm_mgdl[k], alone.cgm_mgdl[0])
        np.testing.assert_array_equal(batch.hr_bpm[k], alone.hr_bpm[0])
        np.testing.assert_array_equal(batch.insulin_u_per_h[k], alone.insulin_u_per_h[0])
        assert batch.km0_saturated_min[k] == alone.km0_saturated_min[0]
    assert [p.name for p in batch.patients] == names
    assert not np.array_equal(batch.bg_mgdl[0], batch.bg_mgdl[1])


def test_noise_free_cgm_trace_holds_and_clips_each_sample_as_read_does():
    """The vectorised noise-free trace equals read() at every sample, held between samples."""
    params = SensorParams()
    gs = np.linspace(20.0, 450.0, 103)
    gs[50] = np.nan  # a sample instant
    trace = CGM(params, noise=False).trace(gs)
    cgm = CGM(params, noise=False)
    expected = [cgm.read(m - m % params.sample_min, float(gs[m - m % params.sample_min]))
                for m in range(len(gs))]
    np.testing.assert_array_equal(trace, expected)
    assert trace[0] == 40.0 and trace[-1] == 400.0 and trace[3] == trace[0]
    assert np.isnan(trace[54]) and trace[55] == gs[55]
