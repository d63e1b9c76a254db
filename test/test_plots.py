"""The PNG figures: written, valid, of a fixed size, and drawn from the data they are given."""

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from matplotlib.image import imread

from t1d_ap.plots import BAND_ALPHA, DPI, FIGSIZE_IN, population_figure, POPULATION_COLORS
from t1d_ap.plots import trial_figure

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
WIDTH, HEIGHT = int(FIGSIZE_IN[0] * DPI), int(FIGSIZE_IN[1] * DPI)


def _png_size(path):
    """Width and height from the IHDR chunk, read by hand (no image library involved)."""
    data = Path(path).read_bytes()
    assert data[:8] == PNG_SIGNATURE
    length, kind = struct.unpack('>I4s', data[8:16])
    assert kind == b'IHDR' and length == 13
    return struct.unpack('>II', data[16:24])


def _band_pixels(path, color):
    """Pixels of a band drawn alone over white: colour c at alpha a shows as 1 - a (1 - c)."""
    img = imread(path)[:, :, :3]
    want = 1.0 - BAND_ALPHA * (1.0 - np.asarray(to_rgb(color)))
    return int(np.count_nonzero(np.all(np.abs(img - want) < 0.02, axis=2)))


def _population(spread, n=12, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 601.0)
    base = 140.0 - 40.0 * np.exp(-((t - 240.0) / 60.0) ** 2)
    offsets = np.linspace(-spread, spread, n)
    rng.shuffle(offsets)
    return t, base[None, :] + offsets[:, None]


def _trial():
    t = np.arange(0.0, 361.0)
    bg = 120 + 30 * np.sin(t / 40.0)
    cgm = np.full_like(bg, np.nan)
    cgm[::5] = bg[::5] + 3.0  # a reading every 5 min in a per-minute array
    hr = np.where((t >= 120) & (t < 165), 130.0, 70.0)
    ins = np.full_like(t, 1.1)
    ins[60] += 6.0 * 60  # a 6 U bolus delivered in minute 60
    return t, bg, cgm, hr, ins


MARKERS = dict(exercise=(120, 165), meals=[(60, 50.0)])


def test_trial_figure_writes_a_png_of_the_fixed_size(tmp_path):
    t, bg, cgm, hr, ins = _trial()
    out = trial_figure(tmp_path / 'trial.png', t, bg, cgm, hr, ins,
                       events=dict(MARKERS, boluses=[(60, 6.0)]), title='adult#001')
    assert out == str(tmp_path / 'trial.png')
    assert _png_size(out) == (WIDTH, HEIGHT)
    assert imread(out).shape[:2] == (HEIGHT, WIDTH)


def test_trial_figure_accepts_scenario_objects_and_missing_panels(tmp_path):
    from t1d_common.records import Dose, Meal
    t, bg, cgm, hr, ins = _trial()
    events = dict(exercise=[(120, 165), (240, 260)], meals=[Meal(60, 50.0, 15), 200],
                  boluses=[Dose(60, 6.0), 200.0])
    out = trial_figure(str(tmp_path / 'a.png'), t, bg, cgm, None, ins, events=events)
    assert _png_size(out) == (WIDTH, HEIGHT)
    out = trial_figure(tmp_path / 'b.png', t, bg, cgm[::5], hr, None, cgm_t_min=t[::5])
    assert _png_size(out) == (WIDTH, HEIGHT)


def test_trial_figure_draws_the_data(tmp_path):
    t, bg, cgm, hr, ins = _trial()
    a = trial_figure(tmp_path / 'a.png', t, bg, cgm, hr, ins, events=MARKERS)
    b = trial_figure(tmp_path / 'b.png', t, bg - 40, cgm, hr, ins, events=MARKERS)
    assert not np.array_equal(imread(a), imread(b))


def test_trial_figure_rejects_mismatched_lengths(tmp_path):
    t, bg, cgm, hr, ins = _trial()
    with pytest.raises(ValueError):
        trial_figure(tmp_path / 'x.png', t, bg[:-1], cgm, hr, ins)


def test_population_figure_writes_a_png_of_the_fixed_size(tmp_path):
    t, x = _population(20.0)
    out = population_figure(tmp_path / 'p.png', t, x, 'BG (mg/dL)', title='BG',
                            markers=MARKERS, hlines=(70, 180))
    assert _png_size(out) == (WIDTH, HEIGHT)


def test_population_figure_is_deterministic(tmp_path):
    t, x = _population(20.0)
    a = population_figure(tmp_path / 'a.png', t, x, 'BG (mg/dL)', markers=MARKERS)
    b = population_figure(tmp_path / 'b.png', t, x, 'BG (mg/dL)', markers=MARKERS)
    assert Path(a).read_bytes() == Path(b).read_bytes()


def test_population_band_follows_the_spread(tmp_path):
    # Same median, interquartile range 8 times wider: the band must cover much more area.
    t, narrow = _population(5.0)
    _, wide = _population(40.0)
    a = population_figure(tmp_path / 'narrow.png', t, narrow, 'BG (mg/dL)')
    b = population_figure(tmp_path / 'wide.png', t, wide, 'BG (mg/dL)')
    assert not np.array_equal(imread(a), imread(b))
    n_narrow = _band_pixels(a, POPULATION_COLORS[0])
    n_wide = _band_pixels(b, POPULATION_COLORS[0])
    assert n_narrow > 0
    assert n_wide > 3 * n_narrow


def test_population_band_is_the_interquartile_range(tmp_path):
    # numpy's linear quartiles of 8 values interpolate order statistics 2-3 and 6-7 (1-based),
    # so moving the lowest and the highest trace further out must not change the figure,
    # while moving a trace of the middle half must.
    t, x = _population(20.0, n=8)
    order = np.argsort(x[:, 0])
    outer, inner = x.copy(), x.copy()
    outer[order[0]] -= 50.0
    outer[order[-1]] += 50.0
    inner[order[2]] -= 5.0
    kw = dict(ylabel='BG (mg/dL)', markers=MARKERS, ylim=(0, 250))
    a = population_figure(tmp_path / 'a.png', t, x, **kw)
    b = population_figure(tmp_path / 'b.png', t, outer, **kw)
    c = population_figure(tmp_path / 'c.png', t, inner, **kw)
    assert _band_pixels(a, POPULATION_COLORS[0]) > 0
    assert np.array_equal(imread(a), imread(b))
    assert not np.array_equal(imread(a), imread(c))


def test_second_population_is_drawn_in_another_colour(tmp_path):
    t, x = _population(20.0)
    _, y = _population(20.0, seed=1)
    one = population_figure(tmp_path / 'one.png', t, x, 'BG (mg/dL)')
    two = population_figure(tmp_path / 'two.png', t, x, 'BG (mg/dL)', traces2=y - 60.0,
                            label='control', label2='intervention')
    assert _band_pixels(one, POPULATION_COLORS[1]) == 0
    assert _band_pixels(two, POPULATION_COLORS[1]) > 1000


def test_population_figure_handles_nan_and_single_traces(tmp_path):
    t, x = _population(20.0)
    x[:, 100:150] = np.nan   # no patient has data here: a gap, not an error
    x[3, :] = np.nan
    out = population_figure(tmp_path / 'nan.png', t, x, 'BG (mg/dL)')
    assert _png_size(out) == (WIDTH, HEIGHT)
    out = population_figure(tmp_path / 'one.png', t, x[0], 'BG (mg/dL)')
    assert _png_size(out) == (WIDTH, HEIGHT)


def test_population_figure_rejects_a_wrong_shape(tmp_path):
    t, x = _population(20.0)
    with pytest.raises(ValueError):
        population_figure(tmp_path / 'x.png', t, x[:, :-1], 'BG (mg/dL)')
    with pytest.raises(ValueError):
        population_figure(tmp_path / 'x.png', t, x, 'BG (mg/dL)', traces2=x[:, :10])


def test_plots_never_touch_pyplot(tmp_path):
    # No display, no global backend switch and no figures left open in pyplot's registry.
    env = {k: v for k, v in os.environ.items() if k not in ('DISPLAY', 'WAYLAND_DISPLAY')}
    env['MPLBACKEND'] = 'TkAgg'  # would fail without a display if pyplot were used
    probe = Path(__file__).resolve().parent / 'scripts' / 'plot_probe.py'
    out = subprocess.run([sys.executable, probe, tmp_path / 's.png'], check=True,
                         capture_output=True, text=True, env=env)
    assert out.stdout.strip() == 'False'
    assert _png_size(tmp_path / 's.png') == (WIDTH, HEIGHT)
