"""Waveform tables and the waveform file format (docs/formats.md, waveform files)."""

import numpy as np
import pytest

from worm_env.waveforms import (
    WaveformError,
    knots_table,
    load_waveform_csv,
    sample_table,
    save_waveform_csv,
    shape_table,
)


@pytest.mark.parametrize("shape", ["sine", "sawtooth", "trapezoid", "square"])
def test_shapes_start_low_and_span_the_range(shape):
    t = shape_table(shape, 0.0, 150.0)
    assert t[0] == pytest.approx(0.0)
    assert t.min() >= 0.0 and t.max() == pytest.approx(150.0, rel=0.01)
    assert len(t) == 256


def test_sample_table_interpolates_periodically():
    table = np.array([0.0, 10.0, 20.0, 10.0])
    v = np.asarray(sample_table(table, 4.0, 1.0 / 16, 8))  # 4 Hz, 16 samples/s: one table entry per sample
    np.testing.assert_allclose(v, [0, 10, 20, 10, 0, 10, 20, 10, 0])


def test_knots_table_maps_to_voltage_range():
    t = np.asarray(knots_table(np.array([-1.0, 1.0]), 0.0, 150.0, n=4))
    np.testing.assert_allclose(t, [0.0, 75.0, 150.0, 75.0])


def test_csv_round_trip(tmp_path):
    table = shape_table("sawtooth", 0.0, 150.0)
    save_waveform_csv(tmp_path / "w.csv", table, period=2e-3)
    back, period = load_waveform_csv(tmp_path / "w.csv")
    np.testing.assert_allclose(back, table, atol=1e-6)
    assert period == pytest.approx(2e-3)


def test_csv_errors(tmp_path):
    p = tmp_path / "short.csv"
    p.write_text("t,voltage\n0,0\n1e-5,1\n")
    with pytest.raises(WaveformError, match="at least 256 rows"):
        load_waveform_csv(p)
    p.write_text("time,volts\n0,0\n")
    with pytest.raises(WaveformError, match="header row starting with 't,voltage'"):
        load_waveform_csv(p)
    rows = "\n".join(f"{i * 1e-5 if i != 100 else 0.0},{i % 7}" for i in range(300))
    p.write_text("t,voltage\n" + rows + "\n")
    with pytest.raises(WaveformError, match="row 102: t must increase strictly"):
        load_waveform_csv(p)


# ---------------------------------------------------------------- issue 10: the CSV reader
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from worm_env.errors import InputError  # noqa: E402


@given(head=st.sampled_from(["t,voltage", "T,Voltage", "t", "", "voltage,t", "t,voltage,extra"]),
       rows=st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True)),
                     max_size=300),
       tail=st.binary(max_size=20), uniform=st.booleans())
def test_arbitrary_waveform_files_give_a_table_or_an_input_error(tmp_path_factory, head, rows, tail, uniform):
    from worm_env.waveforms import load_waveform_csv

    if uniform and rows:
        rows = [(i * 1e-5, v) for i, (_, v) in enumerate(rows)]
    path = tmp_path_factory.mktemp("w") / "w.csv"
    path.write_bytes(("\n".join([head, *(f"{t!r},{v!r}" for t, v in rows)]) + "\n").encode() + tail)
    try:
        table, period = load_waveform_csv(path)
    except InputError:
        return
    assert len(table) >= 256 and period > 0 and np.all(np.isfinite(table))


def test_waveform_with_a_1000_s_period_loads_but_its_cost_is_known(tmp_path):
    from worm_env.simulate import run_cost
    from worm_env.waveforms import load_waveform_csv, save_waveform_csv, shape_table

    save_waveform_csv(tmp_path / "w.csv", shape_table("sine", 0.0, 150.0), period=1000.0)
    _, period = load_waveform_csv(tmp_path / "w.csv")
    assert run_cost(1.0 / period, 20, 200)["substeps"] > 1e10  # what worm-sim refuses up front


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=32), st.floats(50.0, 2000.0))
def test_a_band_limited_drive_has_no_harmonic_above_the_band_and_stays_in_range(knots, freq):
    """The cut leaves nothing above the band's top, keeps the mean, and scales (never clips) the swing
    into [v_min, v_max]; a drive already inside the band comes back unchanged. In float64 (the scope
    says so: without it the test passed only after another test had switched JAX to 64 bits)."""
    from worm_env.precision import float64
    from worm_env.waveforms import band_limited, out_of_band_fraction

    table = np.asarray(knots_table(np.asarray(knots), 0.0, 150.0), float)
    hi = 706.0
    with float64():
        cut = np.asarray(band_limited(table, freq, hi, 0.0, 150.0))
        again = np.asarray(band_limited(cut, freq, hi, 0.0, 150.0))
    assert cut.dtype == np.float64
    assert cut.min() >= -1e-9 and cut.max() <= 150.0 + 1e-9
    assert cut.mean() == pytest.approx(table.mean(), abs=1e-9)
    assert out_of_band_fraction(cut, freq, hi) < 1e-12
    if freq > hi:  # not even the fundamental is trusted: a constant drive
        assert np.ptp(cut) < 1e-9
    np.testing.assert_allclose(again, cut, atol=1e-9)


def test_the_out_of_band_share_of_a_square_wave_follows_its_odd_harmonics():
    """A square wave's k-th odd harmonic carries power 1/k^2: at 100 Hz with the band's top at 706 Hz,
    the harmonics 9, 11, ... hold 1 - (1 + 1/9 + 1/25 + 1/49) / (pi^2 / 8) of it."""
    from worm_env.waveforms import out_of_band_fraction

    expected = 1.0 - (1 + 1 / 9 + 1 / 25 + 1 / 49) / (np.pi**2 / 8)
    square = shape_table("square", 0.0, 150.0, n=4096)
    assert out_of_band_fraction(square, 100.0, 706.0) == pytest.approx(expected, rel=2e-3)
    assert out_of_band_fraction(shape_table("sine", 0.0, 150.0), 700.0, 706.0) < 1e-20
