"""Tables: ours beside the paper's, as CSV rows and markdown."""

from __future__ import annotations

import csv
from pathlib import Path

from t1d_ap.paper.arms import ARM_QUANTITIES
from t1d_ap.paper.identification import _paper_id, _paper_tf, BetaRow, TF_VARIANTS, TFRow
from t1d_ap.paper.published import PAPER_TF_ACCURACY, PAPER_TF_ESTIMATES
from t1d_ap.paper.stats import _summary, fmt, median_iqr
from virtual_patient.exercise import ExerciseParams, PAPER_BETA_PER_BPM


#: The paper's table "Physical Activity Model Parameters": name, value, unit as printed.
PAPER_EXERCISE_PARAMS = (
    ('gamma', 1.2, 'Dimensionless'),
    ('epsilon', 0.01, 'Dimensionless'),
    ('tau_h', 10.0, '[min]'),
    ('kappa', 0.1151, '[min]'),
    ('tau_theta', 180.0, '[min]'),
)
#: Summary rows exactly as the paper prints them (median(25th,75th) / median(IQR)).
PAPER_BETA_SUMMARY = '0.0046(0.0148,0.0678)'
PAPER_TF_SUMMARY = {'tau': '15(10,15)', 'K': '2.72(1.45,5.17)', 'T': '103.80(59.92,538.62)',
                    'fit': '0.8775(0.8111,0.9206)', 'rmse': '1.8981(1.2072,4.3821)'}


def _write_csv(path: Path, header, rows) -> None:
    with open(path, 'w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for row in rows:
            # Shortest round-trip text: the CSVs are data, read back by tests and scripts.
            writer.writerow(['' if v is None else (repr(float(v)) if isinstance(v, float) else v)
                             for v in row])


def markdown_table(header, rows) -> str:
    """Return a GitHub markdown table.

    Parameters
    ----------
    header : sequence of str
        Column titles.
    rows : sequence of sequence of str
        Cells, already formatted.

    Returns
    -------
    str
        The table, one line per row, ending with a newline.
    """
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def exercise_params_table(ex: ExerciseParams = ExerciseParams()):
    """Return (header, csv rows, markdown rows) of the exercise parameters, ours and the paper's.

    Parameters
    ----------
    ex : ExerciseParams
        Our nominal parameters.

    Returns
    -------
    tuple
        Header, rows of numbers for the CSV, rows of strings for markdown.
    """
    ours = {'gamma': (ex.gamma, 'dimensionless'), 'epsilon': (ex.eps_per_bpm, '1/bpm'),
            'tau_h': (ex.tau_h_min, 'min'), 'kappa': (ex.kappa_per_min, '1/min'),
            'tau_theta': (ex.tau_theta_min, 'min')}
    header = ('parameter', 'paper value', 'paper unit', 'our value', 'our unit')
    rows: list[tuple[str, float | None, str, float, str]] = [
        (name, value, unit, ours[name][0], ours[name][1])
        for name, value, unit in PAPER_EXERCISE_PARAMS]
    rows += [('HR_b', None, 'not given', ex.hr_b_bpm, 'bpm'),
             ('exercise threshold (measured HR)', None, 'not given', ex.threshold_bpm, 'bpm'),
             ('floor of 1 - eps w', None, 'not given', ex.km0_factor_min, 'dimensionless')]
    md = [(r[0], '-' if r[1] is None else f'{r[1]:g}', r[2], f'{r[3]:g}', r[4]) for r in rows]
    return header, rows, md


def _tf_by(rows: list[TFRow]) -> dict:
    return {(r.variant, r.patient): r for r in rows}


def tf_tables(rows: list[TFRow], names: list[str]):
    """Return the markdown of the transfer-function tables (estimates; accuracy; summary).

    Parameters
    ----------
    rows : list of TFRow
        Our identified transfer functions.
    names : list of str
        Patient names, in table order.

    Returns
    -------
    estimates_md, accuracy_md, summary_md : str
        Patient-by-patient K, T, tau beside the paper's; FIT, RMSE beside the paper's; the
        median (IQR) of each quantity.
    """
    by = _tf_by(rows)
    variants = list(TF_VARIANTS)
    head = ['patient (paper #)', 'paper tau', 'paper K', 'paper T']
    for v in variants:
        head += [f'{v} tau', f'{v} K', f'{v} T']
    est, acc = [], []
    acc_head = ['patient (paper #)', 'paper FIT', 'paper RMSE']
    for v in variants:
        acc_head += [f'{v} FIT', f'{v} RMSE']
    for name in names:
        pid = _paper_id(name)
        (tau, K, T), (fit, rm) = _paper_tf(pid)
        label = f'{name} ({pid})' if pid else f'{name} (-)'
        e = [label, fmt('tau', tau), fmt('K', K), fmt('T', T)]
        a = [label, fmt('fit', fit), fmt('rmse', rm)]
        for v in variants:
            r = by[(v, name)]
            star = ' *' if r.at_bound else ''
            e += [fmt('tau', r.tau_min), fmt('K', r.K_mgdl_per_bpm) + star,
                  fmt('T', r.T_min) + star]
            a += [fmt('fit', r.fit), fmt('rmse', r.rmse_mgdl)]
        est.append(e)
        acc.append(a)
    paper = {'tau': [v[0] for v in PAPER_TF_ESTIMATES.values()],
             'K': [v[1] for v in PAPER_TF_ESTIMATES.values()],
             'T': [v[2] for v in PAPER_TF_ESTIMATES.values()],
             'slope': [v[1] / v[2] for v in PAPER_TF_ESTIMATES.values()],
             'fit': [v[0] for v in PAPER_TF_ACCURACY.values()],
             'rmse': [v[1] for v in PAPER_TF_ACCURACY.values()]}
    sum_head = ['source', 'tau (min)', 'K (mg/dL/bpm)', 'T (min)', 'K/T (mg/dL/min/bpm)', 'FIT',
                'RMSE (mg/dL)', 'K, T at a bound']
    summary = [['paper, as printed', PAPER_TF_SUMMARY['tau'], PAPER_TF_SUMMARY['K'],
                PAPER_TF_SUMMARY['T'], '-', PAPER_TF_SUMMARY['fit'], PAPER_TF_SUMMARY['rmse'],
                '-'],
               ['paper, recomputed from its 9 rows'] + [
                   _summary(k, paper[k]) for k in ('tau', 'K', 'T', 'slope', 'fit', 'rmse')]
               + ['-']]
    for v in variants:
        mine = [by[(v, n)] for n in names]
        summary.append([f'ours: {TF_VARIANTS[v][0]} ({v})',
                        _summary('tau', [r.tau_min for r in mine]),
                        _summary('K', [r.K_mgdl_per_bpm for r in mine]),
                        _summary('T', [r.T_min for r in mine]),
                        _summary('slope', [r.slope for r in mine]),
                        _summary('fit', [r.fit for r in mine]),
                        _summary('rmse', [r.rmse_mgdl for r in mine]),
                        f'{sum(r.at_bound for r in mine)} of {len(mine)}'])
    return (markdown_table(head, est), markdown_table(acc_head, acc),
            markdown_table(sum_head, summary))


def beta_table(rows: list[BetaRow]):
    """Return (header, csv rows, markdown) of beta per patient beside the paper's.

    Parameters
    ----------
    rows : list of BetaRow
        Our betas.

    Returns
    -------
    tuple
        Header, CSV rows, the markdown table (with the paper's summary row and ours).
    """
    header = ('patient', 'paper_id', 'paper_beta_per_bpm', 'model_beta_per_bpm',
              'beta_from_bg_per_bpm', 'beta_from_cgm_per_bpm', 'beta_from_noisy_cgm_per_bpm',
              'rmse_bg_mgdl', 'rmse_cgm_mgdl', 'rmse_noisy_cgm_mgdl')
    csv_rows = [(r.patient, r.paper_id, r.paper_beta, r.model_beta, r.beta_bg, r.beta_cgm,
                 r.beta_cgm_noisy, r.rmse_bg, r.rmse_cgm, r.rmse_cgm_noisy) for r in rows]
    md_head = ['patient (paper #)', 'paper beta', 'model beta', 'PEM from BG',
               'PEM from CGM (noise-free)', 'PEM from CGM (noisy)']
    md = [[f'{r.patient} ({r.paper_id or "-"})', fmt('beta', r.paper_beta),
           fmt('beta', r.model_beta), fmt('beta', r.beta_bg), fmt('beta', r.beta_cgm),
           fmt('beta', r.beta_cgm_noisy)] for r in rows]
    md.append(['median (25th, 75th)', f'printed {PAPER_BETA_SUMMARY}; recomputed '
               + _summary('beta', PAPER_BETA_PER_BPM),
               _summary('beta', [r.model_beta for r in rows]),
               _summary('beta', [r.beta_bg for r in rows]),
               _summary('beta', [r.beta_cgm for r in rows]),
               _summary('beta', [r.beta_cgm_noisy for r in rows])])
    return header, csv_rows, markdown_table(md_head, md)


def arms_table(summaries: list[dict]):
    """Return (header, csv rows, markdown) of the arms' numeric summaries.

    Parameters
    ----------
    summaries : list of dict
        :func:`summarize_arm` of each arm.

    Returns
    -------
    tuple
        Header, CSV rows (one per arm and quantity: median, 25th, 75th over patients and the
        median trace's value), and the markdown table (median (25th, 75th) over patients).
    """
    header = ('arm', 'exercise_model', 'quantity', 'unit', 'median', 'p25', 'p75',
              'median_trace')
    csv_rows, md = [], []
    for s in summaries:
        model = s.get('exercise_model', 'paper')
        cells = [s['title'], model]
        for key, (title, unit) in ARM_QUANTITIES.items():
            med, q25, q75 = median_iqr(s['per_patient'][key])
            csv_rows.append((s['arm'], model, key, unit, med, q25, q75,
                             s['median_trace'][key]))
            kind = 'bg' if unit == 'mg/dL' else 'tau'
            cells.append(f'{fmt(kind, med)} ({fmt(kind, q25)}, {fmt(kind, q75)})')
        cells.append(f'{s["below_70"]} of {len(s["patients"])}')
        md.append(cells)
    md_head = (['arm', 'model'] + [f'{t} ({u})' for t, u in ARM_QUANTITIES.values()]
               + ['patients < 70 mg/dL'])
    return header, csv_rows, markdown_table(md_head, md)
