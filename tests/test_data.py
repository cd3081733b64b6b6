"""Measured data: records and campaigns, and a clear error naming file and row."""

import json

import numpy as np
import pytest

import feh_jax as fj


def _write(path, t, w, extra=None):
    cols = ["t", "w"] + list(extra or {})
    rows = [cols] + [[t[i], w[i]] + [extra[c][i] for c in extra or {}] for i in range(len(t))]
    path.write_text("\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def _sine(T=10.0, fs=60.0):
    t = np.arange(int(T * fs)) / fs
    return t, 0.0089 * np.sin(2 * np.pi * 3.6 * t)


def test_record_roundtrip_keeps_extra_columns(tmp_path):
    t, w = _sine()
    p = _write(tmp_path / "r.csv", t, w, {"V": np.cos(t)})
    r = fj.load_record(p, U=0.63)
    assert r.U == 0.63 and np.allclose(r.extra["V"], np.cos(t))
    assert r.harmonic()["frequency_Hz"] == pytest.approx(3.6, rel=1e-6)


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda t, w: (t, np.where(np.arange(len(w)) == 7, np.nan, w)), "row 9: non-finite w"),
        (lambda t, w: (np.where(np.arange(len(t)) == 5, t[4], t), w), "row 7: time repeats"),
        (lambda t, w: (np.where(np.arange(len(t)) == 5, t[3], t), w), "time goes backwards"),
        (lambda t, w: (t + 0.005 * (np.arange(len(t)) % 2), w), "uneven sampling"),
        (lambda t, w: (t, w * 1000), "amplitude of 8.88.*in millimetres"),
        (lambda t, w: (t[:120], w[:120]), "periods"),
    ],
)
def test_record_errors_name_file_and_row(tmp_path, mutate, match):
    t, w = mutate(*_sine())
    p = _write(tmp_path / "bad.csv", t, w)
    with pytest.raises(ValueError, match=match) as e:
        fj.load_record(p, U=0.63)
    assert "bad.csv" in str(e.value)


def test_resample_only_when_asked(tmp_path):
    t, w = _sine()
    t = t.copy()
    t[100:] += 0.004  # one long gap
    w = 0.0089 * np.sin(2 * np.pi * 3.6 * t)
    p = _write(tmp_path / "gap.csv", t, w)
    with pytest.raises(ValueError, match="resample"):
        fj.load_record(p, U=0.63)
    r = fj.load_record(p, U=0.63, resample=True)
    assert np.allclose(np.diff(r.t), np.diff(r.t)[0])


def test_campaign_manifest(tmp_path):
    t, w = _sine()
    _write(tmp_path / "a.csv", t, w)
    _write(tmp_path / "b.csv", t, 0.5 * w)
    m = tmp_path / "c.json"
    m.write_text(
        json.dumps(
            {
                "name": "x",
                "records": [
                    {"file": "a.csv", "U": 0.6},
                    {"file": "b.csv", "U": 0.62, "rho_f": 998},
                ],
            }
        )
    )
    c = fj.load_campaign(m)
    assert len(c) == 2 and c.records[1].rho_f == 998 and list(c.U) == [0.6, 0.62]
    m.write_text(json.dumps({"records": [{"file": "a.csv"}]}))
    with pytest.raises(ValueError, match="missing flow speed"):
        fj.load_campaign(m)
    m.write_text(json.dumps({"records": [{"file": "nope.csv", "U": 0.6}]}))
    with pytest.raises(ValueError, match="no such file"):
        fj.load_campaign(m)
    with pytest.raises(ValueError, match="missing flow speed"):
        fj.validate_record(t, w, U=None)


def test_string_speed_in_a_campaign_is_a_clear_error(tmp_path):
    t, w = _sine()
    _write(tmp_path / "a.csv", t, w)
    m = tmp_path / "c.json"
    m.write_text(json.dumps({"records": [{"file": "a.csv", "U": "0.63"}]}))
    with pytest.raises(ValueError, match=r"records\[0\] \(a.csv\): U must be a number.*'0.63'"):
        fj.load_campaign(m)
    m.write_text(json.dumps({"records": [{"file": "a.csv", "U": 0.63, "discard": "x"}]}))
    with pytest.raises(ValueError, match="discard must be a number"):
        fj.load_campaign(m)


def test_record_built_in_python_runs_the_loading_checks():
    t, w = _sine()
    assert fj.Record(t=t, w=w, U=np.float64(0.63)).U == 0.63
    with pytest.raises(ValueError, match="in millimetres"):
        fj.Record(t=t, w=1000 * w, U=0.63)
    with pytest.raises(ValueError, match="U must be a number"):
        fj.Record(t=t, w=w, U="0.63")
    with pytest.raises(ValueError, match="periods"):
        fj.Record(t=t[:120], w=w[:120], U=0.63)
    with pytest.raises(ValueError, match="uneven sampling"):
        fj.Record(t=t + 0.005 * (np.arange(len(t)) % 2), w=w, U=0.63)


def test_unit_message_says_what_was_seen():
    t, w = _sine()
    with pytest.raises(ValueError, match=r"amplitude of 0.82\d*.*against a beam of 0.108 m"):
        fj.validate_record(t, w / 0.108 * 10, U=0.63, L=0.108)


def test_resample_refuses_long_gaps_and_reports_the_filled_fraction(tmp_path):
    t, w = _sine(T=20.0)
    keep = (t < 8.0) | (t >= 9.5)  # a 1.5-s gap: 90 samples missing
    p = _write(tmp_path / "gap.csv", t[keep], w[keep])
    with pytest.raises(ValueError, match=r"gap of 1.5.*90 missing samples.*max_gap"):
        fj.load_record(p, U=0.63, resample=True)
    r = fj.load_record(p, U=0.63, resample=True, max_gap=100)
    assert r.filled_fraction == pytest.approx(90 / len(r.t))
    short = np.ones(len(t), bool)
    short[[50, 51, 300]] = False  # gaps of 2 and 1 samples are bridged
    r = fj.load_record(_write(tmp_path / "s.csv", t[short], w[short]), U=0.63, resample=True)
    assert r.filled_fraction == pytest.approx(3 / len(r.t))


def test_a_record_without_motion_is_refused_by_name():
    """An all-zero record failed inside LAPACK ("SVD did not converge")."""
    t, _ = _sine()
    with pytest.raises(ValueError, match=r"zeros.csv: w does not vary \(every sample is 0 m\)"):
        fj.validate_record(t, np.zeros_like(t), where="zeros.csv", U=0.63)
