"""The whole reproduction: every stage in turn, and the files it writes."""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

from t1d_ap.paper.arms import ARMS, simulate_arm, summarize_arm
from t1d_ap.paper.fasting import FASTING_BG_MGDL, fasting_population
from t1d_ap.paper.figures import (
    arm_figures, bode_data, bode_figure, exercise_states_figure)
from t1d_ap.paper.identification import (
    _paper_id, _paper_tf, estimate_betas, identify_population, long_step)
from t1d_ap.paper.page import render_markdown
from t1d_ap.paper.results import FILES, Reproduction
from t1d_ap.paper.signals import exercise_states
from t1d_ap.paper.stats import fmt
from t1d_ap.paper.tables import (
    _write_csv, arms_table, beta_table, exercise_params_table, markdown_table, tf_tables)
from t1d_ap.scenario import load_scenario


PACKAGE = 't1d_exercise_ap'


def default_scenario_dir() -> Path:
    """Return the directory of the shipped scenarios (source tree, or the installed share).

    Returns
    -------
    pathlib.Path
        A directory holding ``paper_control.yaml``.

    Raises
    ------
    FileNotFoundError
        If none is found.
    """
    import sys
    candidates = [Path(__file__).resolve().parents[2] / 'scenarios',
                  Path(sys.prefix) / 'share' / PACKAGE / 'scenarios']
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'scenarios')
    except Exception:  # noqa: B902 - not a ROS install, or the package is not in the index
        pass
    for c in candidates:
        if (c / 'paper_control.yaml').is_file():
            return c
    raise FileNotFoundError('cannot find the shipped scenarios (paper_control.yaml); give '
                            '--scenarios DIR')


def reproduce(out_dir, bg_mgdl: float = FASTING_BG_MGDL, scenario_dir=None,
              progress=None) -> Reproduction:
    """Reproduce the paper's in-silico results into ``out_dir``.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output directory (created).
    bg_mgdl : float
        Common fasting plasma glucose at the start, mg/dL (the paper's 125).
    scenario_dir : str or os.PathLike or None
        Directory of ``paper_*.yaml``; None: the shipped scenarios.
    progress : callable or None
        Called with one line of text at the end of each stage.

    Returns
    -------
    Reproduction
        The results and the files written (:data:`FILES`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sdir = default_scenario_dir() if scenario_dir is None else Path(scenario_dir)
    rep = Reproduction(out_dir=out)
    n_stages = 8
    clock = [time.perf_counter(), 0]

    def done(label):
        now = time.perf_counter()
        clock[1] += 1
        rep.timings[label] = now - clock[0]
        clock[0] = now
        if progress:
            progress(f'[{clock[1]}/{n_stages}] {label} ({rep.timings[label]:.1f} s)')

    patients, rep.steady = fasting_population(None, bg_mgdl)
    done(f'steady states at {bg_mgdl:g} mg/dL for {len(patients)} adults')

    rep.states = exercise_states()
    st = rep.states
    _write_csv(out / 'fig_exercise_states.csv', ('t_min', 'u_hr_bpm', 'h_bpm', 'theta', 'w_bpm'),
               zip(st.t_min, st.u_hr_bpm, st.h_bpm, st.theta, st.w_bpm))
    exercise_states_figure(out / 'fig_exercise_states.png', st)
    done('exercise signals h, theta, w (figure)')

    for arm in ARMS:
        trial = load_scenario(sdir / arm.scenario_file)
        rep.arms[arm.key] = simulate_arm(arm, trial, patients, 'paper')
        rep.arms_bench[arm.key] = simulate_arm(arm, trial, patients, 'bench')
    rep.no_exercise = simulate_arm(ARMS[0], rep.arms['control'].trial, patients,
                                   exercise_model='none')
    rep.summaries = [summarize_arm(a) for a in rep.arms.values()]
    rep.summaries_bench = [summarize_arm(a) for a in rep.arms_bench.values()]
    for a in list(rep.arms.values()) + list(rep.arms_bench.values()):
        rep.warnings.extend(a.warnings)
    done('four clinical arms simulated (paper and bench exercise models)')

    arm_figures(out, rep.arms, rep.arms_bench)
    done('arm figures')

    long_result = long_step(patients)
    rep.tf_rows = identify_population(rep.arms['control'], long_result)
    done('transfer functions identified (3 variants x 10 adults)')

    rep.beta_rows = estimate_betas(rep.arms['control'], patients)
    done('beta re-estimated by PEM (3 observation kinds x 10 adults)')

    bode_figure(out / 'fig_bode.png', rep.tf_rows)
    _write_csv(out / 'bode.csv', ('source', 'patient', 'w_rad_per_min', 'magnitude_db',
                                  'phase_deg'), bode_data(rep.tf_rows))
    done('Bode diagrams')

    _write_outputs(rep, patients)
    done('tables, summary.json and paper.md')
    rep.files = [str(out / f) for f in FILES]
    return rep


def _jsonable(value):
    """Return ``value`` with NaN and infinities as None (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_outputs(rep: Reproduction, patients: list) -> None:
    out = rep.out_dir
    header, rows, md = exercise_params_table()
    _write_csv(out / 'table_exercise_params.csv', header, rows)
    params_md = markdown_table(header, md)
    (out / 'table_exercise_params.md').write_text(params_md)

    header, rows, beta_md = beta_table(rep.beta_rows)
    _write_csv(out / 'table_beta.csv', header, rows)
    (out / 'table_beta.md').write_text(beta_md)

    names = [p.name for p in patients]
    tf_header = ('patient', 'paper_id', 'variant', 'tau_min', 'K_mgdl_per_bpm', 'T_min',
                 'K_over_T', 'fit', 'rmse_mgdl', 'n_samples', 'at_bound', 'paper_tau_min',
                 'paper_K_mgdl_per_bpm', 'paper_T_min', 'paper_fit', 'paper_rmse_mgdl')
    tf_csv = []
    for r in rep.tf_rows:
        pid = _paper_id(r.patient)
        (ptau, pk, pt), (pfit, prm) = _paper_tf(pid)
        tf_csv.append((r.patient, pid, r.variant, r.tau_min, r.K_mgdl_per_bpm, r.T_min, r.slope,
                       r.fit, r.rmse_mgdl, r.n, int(r.at_bound), ptau, pk, pt, pfit, prm))
    _write_csv(out / 'table_tf_estimates.csv', tf_header, tf_csv)
    est_md, acc_md, sum_md = tf_tables(rep.tf_rows, names)
    (out / 'table_tf_estimates.md').write_text(
        '### Estimates\n\n' + est_md + '\n### Accuracy\n\n' + acc_md + '\n### Summary\n\n'
        + sum_md)

    header, rows, arms_md = arms_table(rep.summaries + rep.summaries_bench)
    _write_csv(out / 'table_arms.csv', header, rows)
    (out / 'table_arms.md').write_text(arms_md)

    ss_header = ('patient', 'own_gb_mgdl', 'own_basal_u_per_h', 'bg_mgdl', 'basal_u_per_h')
    ss_rows = [(s.patient, s.own_gb_mgdl, s.own_basal_u_per_h, s.bg_mgdl, s.basal_u_per_h)
               for s in rep.steady]
    _write_csv(out / 'table_steady_state.csv', ss_header, ss_rows)
    ss_md = markdown_table(
        ('patient', 'own Gb (mg/dL)', 'own basal (U/h)', 'start BG (mg/dL)',
         'basal at start BG (U/h)'),
        [(s.patient, fmt('bg', s.own_gb_mgdl), fmt('basal', s.own_basal_u_per_h),
          fmt('bg', s.bg_mgdl), fmt('basal', s.basal_u_per_h)) for s in rep.steady])
    (out / 'table_steady_state.md').write_text(ss_md)

    summary = {
        'fasting_bg_mgdl': rep.steady[0].bg_mgdl,
        'steady_states': [{k: v for k, v in asdict(s).items() if k != 'state'}
                          for s in rep.steady],
        'arms': rep.summaries,
        'arms_bench': rep.summaries_bench,
        'transfer_functions': [dict(asdict(r), K_over_T=r.slope) for r in rep.tf_rows],
        'beta': [asdict(r) for r in rep.beta_rows],
        'timings_s': rep.timings,
        'warnings': rep.warnings,
    }
    (out / 'summary.json').write_text(json.dumps(_jsonable(summary), indent=1) + '\n')
    tables = {'params': params_md, 'beta': beta_md, 'estimates': est_md, 'accuracy': acc_md,
              'tf_summary': sum_md, 'arms': arms_md, 'steady': ss_md}
    (out / 'paper.md').write_text(render_markdown(rep, tables))
