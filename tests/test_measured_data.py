"""The measured-data loader (lsindy_torch.data.measured): round trips, every error, properties.

Oracles: tables written here from closed forms or from the simulator (floats written with
repr, so a CSV round trip is exact), np.unwrap on the true signal, and the README numbers of
the real recordings in ../shared/data (skipped when that folder is missing).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from omegaconf import OmegaConf

from lsindy_torch.data.measured import SPEC_KEYS, MeasuredData, load_measured

# the synthetic swings name their angle th without always declaring it
pytestmark = pytest.mark.filterwarnings("ignore::lsindy_torch.data.measured.AngleWarning")

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf" / "data"
DATA = REPO.parent / "shared" / "data"
PI = np.pi


# --------------------------------------------------------------------------- helpers


def write_csv(path: Path, columns: dict, order=None) -> Path:
    """Columns (name -> (N,) values) as a CSV with a header, floats written exactly (repr)."""
    names = list(order or columns)
    n = len(next(iter(columns.values())))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([_cell(columns[c][i]) for c in names])
    return path


def _cell(v):
    if isinstance(v, (str, np.str_)):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))  # shortest exact representation: the round trip is exact


def write_npz(path: Path, columns: dict) -> Path:
    np.savez(path, **{k: np.asarray(v) for k, v in columns.items()})
    return path


def pendulum(t):
    """A damped swing about hanging down, in the file convention (angle from up, so π
    hangs): θ(t) = π + 1.2 e^{-0.1 t} cos 8t, and its exact rate."""
    env = 1.2 * np.exp(-0.1 * t)
    return PI + env * np.cos(8 * t), env * (-0.1 * np.cos(8 * t) - 8 * np.sin(8 * t))


def spec(path, **kw) -> dict:
    base = {"path": path if isinstance(path, list) else str(path), "time": "t",
            "coordinates": ["th"]}
    base.update(kw)
    return base


def row(r: int) -> str:
    """Regex for 1-based data row ``r`` (the word boundary keeps 1 from matching 12)."""
    return rf"data row {r}\b"


@pytest.fixture
def swing(tmp_path):
    """A 4 s pendulum CSV at 50 Hz with velocity and an input column: (path, columns)."""
    t = np.arange(200) / 50.0
    th, dth = pendulum(t)
    cols = {"t": t, "th": th, "dth": dth, "volt": np.sign(np.sin(2 * t))}
    return write_csv(tmp_path / "swing.csv", cols), cols


# --------------------------------------------------------------------------- round trips


def test_csv_round_trip_values(swing):
    path, c = swing
    d = load_measured(spec(path, velocities=["dth"], inputs=["volt"]))
    assert isinstance(d, MeasuredData) and d.validation == []
    (tr,) = d.train
    assert tr.q.shape == (1, 200, 1) and tr.qd.shape == (1, 200, 1) and tr.u.shape == (1, 200, 1)
    np.testing.assert_array_equal(tr.t[0], c["t"])
    np.testing.assert_array_equal(tr.q[0, :, 0], c["th"])
    np.testing.assert_array_equal(tr.qd[0, :, 0], c["dth"])
    np.testing.assert_array_equal(tr.u[0, :, 0], c["volt"])
    assert d.coordinates == ("th",) and d.angles == (False,) and d.inputs == ("volt",)
    assert tr.coordinates == ("th",) and tr.inputs == ("volt",)
    assert d.source["train"] == [{"file": str(path), "trajectory": None, "window": None,
                                  "rows": [1, 200], "t": [0.0, c["t"][-1]], "n_samples": 200}]
    assert d.source["files"] == [str(path.resolve())]


def test_simulated_pendulum_round_trip_with_trajectory_column(tmp_path):
    """Two simulated trajectories in one file, told apart by a `run` column (time restarts)."""
    from lsindy_torch.data.simulate import simulate
    from lsindy_torch.systems import make_system

    sim = simulate(make_system("single_pendulum"), n_trajectories=2, duration=1.0, rate=50.0)
    cols = {"run": np.repeat(["a", "b"], sim.n_samples), "time": sim.t.reshape(-1),
            "theta": sim.q[..., 0].reshape(-1), "omega": sim.qd[..., 0].reshape(-1)}
    path = write_csv(tmp_path / "sim.csv", cols, order=["omega", "time", "run", "theta"])
    d = load_measured({"path": str(path), "time": "time", "coordinates": ["theta"],
                       "velocities": ["omega"], "trajectory": "run", "angles": ["theta"]})
    assert len(d.train) == 2 and d.angles == (True,)
    for k, tr in enumerate(d.train):
        np.testing.assert_array_equal(tr.t[0], sim.t[k])
        np.testing.assert_array_equal(tr.q[0], np.unwrap(sim.q[k], axis=0))
        np.testing.assert_array_equal(tr.qd[0], sim.qd[k])
    S = sim.n_samples
    assert [s["trajectory"] for s in d.source["train"]] == ["a", "b"]
    assert [s["rows"] for s in d.source["train"]] == [[1, S], [S + 1, 2 * S]]


def test_npz_round_trip_column_vectors_and_labels(tmp_path):
    t = np.arange(60) / 20.0
    th, _ = pendulum(t)
    lab = np.repeat([7, 8, 7], 20)  # a label may come back later: each run is a segment
    tt = np.concatenate([t[:20], t[:20], t[:20]])
    path = write_npz(tmp_path / "d.npz", {"t": tt, "th": th[:, None], "traj": lab,
                                          "junk": np.zeros((3, 3))})  # unused: not checked
    d = load_measured(spec(path, trajectory="traj"))
    assert [s["trajectory"] for s in d.source["train"]] == [7, 8, 7]
    json.dumps(d.source)
    b = write_npz(tmp_path / "b.npz", {"t": tt, "th": th, "traj": lab.astype(str).astype("S")})
    assert [s["trajectory"] for s in load_measured(spec(b, trajectory="traj")).source["train"]
            ] == ["7", "8", "7"]  # byte-string labels come back as str
    for k, tr in enumerate(d.train):
        np.testing.assert_array_equal(tr.q[0, :, 0], th[20 * k:20 * (k + 1)])
        np.testing.assert_array_equal(tr.t[0], t[:20])


def test_several_files_keep_their_order(tmp_path):
    t = np.arange(30) / 10.0
    paths = []
    for k in range(3):
        paths.append(str(write_csv(tmp_path / f"f{k}.csv", {"t": t, "th": t * 0 + k})))
    d = load_measured(spec(paths))
    assert [float(tr.q[0, 0, 0]) for tr in d.train] == [0.0, 1.0, 2.0]
    assert [s["file"] for s in d.source["train"]] == paths
    assert len(d.source["files"]) == 3


def test_unwrapping_restores_the_spinning_angle(tmp_path):
    t = np.arange(400) / 100.0
    true = 0.3 + 5.0 * t + 0.5 * np.sin(3 * t)  # several turns
    wrapped = np.angle(np.exp(1j * true))      # (−π, π]
    path = write_csv(tmp_path / "spin.csv", {"t": t, "th": wrapped, "x": np.cos(t)})
    d = load_measured(spec(path, coordinates=["x", "th"], angles=["th"]))
    assert d.angles == (False, True)
    np.testing.assert_allclose(d.train[0].q[0, :, 1], true, atol=1e-12)
    kept = load_measured(spec(path))  # not named as an angle: left wrapped
    np.testing.assert_array_equal(kept.train[0].q[0, :, 0], wrapped)
    assert kept.angles == (False,)


def test_offset_and_scale(tmp_path):
    ms = np.arange(50) * 20.0  # time in milliseconds
    px = 100 + 10 * np.sin(ms / 300)
    th, _ = pendulum(ms / 1000)
    path = write_csv(tmp_path / "o.csv", {"t": ms, "x": px, "th": th})
    d = load_measured(spec(path, coordinates=["x", "th"], angles=["th"],
                           offset={"th": -PI, "x": -100.0}, scale={"x": 0.004, "t": 1e-3}))
    tr = d.train[0]
    np.testing.assert_allclose(tr.t[0], ms * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(tr.q[0, :, 0], (px - 100) * 0.004, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(tr.q[0, :, 1], th - PI, atol=1e-14)  # 0 = hanging down
    assert d.source["offset"] == {"th": -PI, "x": -100.0}


def test_offset_of_an_angle_then_unwrap(tmp_path):
    """The cart-pole convention: wrapped to (−π, π] with π hanging; offset −π, unwrap."""
    t = np.arange(300) / 50.0
    true = 2.5 * np.sin(1.5 * t)  # from hanging, beyond ±π/2 (crosses the ±π cut of the file)
    stored = np.angle(np.exp(1j * (true + PI)))
    path = write_csv(tmp_path / "c.csv", {"t": t, "th": stored})
    d = load_measured(spec(path, angles=["th"], offset={"th": -PI}))
    q = d.train[0].q[0, :, 0]
    np.testing.assert_allclose(q - 2 * PI * np.round((q[0] - true[0]) / (2 * PI)), true,
                               atol=1e-12)


def test_names_rename_and_are_checked(swing):
    path, _ = swing
    d = load_measured(spec(path, names=["phi"], angles=["phi"]))
    assert d.coordinates == ("phi",) and d.train[0].coordinates == ("phi",)
    assert d.angles == (True,)
    for bad, msg in [(["2x"], "not a valid Python identifier"), (["lambda"], "identifier"),
                     (["t"], "time symbol"), (["a", "b"], "2 names for 1")]:
        with pytest.raises(ValueError, match=msg):
            load_measured(spec(path, names=bad))
    with pytest.raises(ValueError, match=r"clash"):
        load_measured(spec(path, coordinates=["th", "dth"], names=["x", "x_dot"]))


def test_windows_become_segments(tmp_path):
    t = np.arange(100) / 10.0  # 0 .. 9.9 s
    lab = np.repeat([0, 1], 50)
    tt = np.concatenate([t[:50], t[:50]])  # two trajectories of 0 .. 4.9 s
    path = write_csv(tmp_path / "w.csv", {"t": tt, "th": np.arange(100.0), "k": lab})
    d = load_measured(spec(path, trajectory="k", windows=[[1.0, 2.0], [3.05, 3.45]]))
    assert len(d.train) == 4
    np.testing.assert_allclose(d.train[0].t[0], np.arange(10, 21) / 10)
    np.testing.assert_allclose(d.train[1].t[0], [3.1, 3.2, 3.3, 3.4])
    np.testing.assert_array_equal(d.train[2].q[0, :, 0], np.arange(60.0, 71.0))
    assert [s["window"] for s in d.source["train"]] == [[1.0, 2.0], [3.05, 3.45]] * 2
    assert [s["rows"] for s in d.source["train"]] == [[11, 21], [32, 35], [61, 71], [82, 85]]
    with pytest.raises(ValueError, match=r"windows \[\[20.0, 30.0\]\] contain no samples"):
        load_measured(spec(path, trajectory="k", windows=[[1.0, 2.0], [20.0, 30.0]]))


def _five_runs(tmp_path):
    t = np.tile(np.arange(20) / 10.0, 5)
    th = np.repeat(np.arange(5.0), 20)
    return write_csv(tmp_path / "r.csv", {"t": t, "th": th, "run": np.repeat(range(5), 20)})


def test_split_by_trajectory(tmp_path):
    path = _five_runs(tmp_path)
    first = lambda parts: [float(tr.q[0, 0, 0]) for tr in parts]
    d = load_measured(spec(path, trajectory="run", split={"by": "trajectory",
                                                          "validation": [1, -1]}))
    assert first(d.train) == [0.0, 2.0, 3.0] and first(d.validation) == [1.0, 4.0]
    d = load_measured(spec(path, trajectory="run", split={"by": "trajectory", "validation": 0.4}))
    assert first(d.train) == [0.0, 1.0, 2.0] and first(d.validation) == [3.0, 4.0]
    d = load_measured(spec(path, trajectory="run",
                           split={"by": "trajectory", "validation": {"fraction": 0.01}}))
    assert first(d.validation) == [4.0]  # at least one segment
    assert d.source["validation"][0]["trajectory"] == "4"
    for bad, msg in [([0, 1, 2, 3, 4], "none is left"), ([5], "out of range"),
                     (2, r"e\.g\. \[2\]"), (0, r"e\.g\. \[0\]"), (1.5, r"in \(0, 1\)"),
                     (0.0, r"in \(0, 1\)")]:
        with pytest.raises(ValueError, match=msg):
            load_measured(spec(path, trajectory="run",
                               split={"by": "trajectory", "validation": bad}))


def test_split_by_time(swing):
    path, c = swing  # 0 .. 3.98 s
    d = load_measured(spec(path, split={"by": "time", "validation": 3.0}))
    assert d.train[0].t[0, -1] < 3.0 <= d.validation[0].t[0, 0]
    assert d.train[0].n_samples + d.validation[0].n_samples == 200
    assert d.source["validation"][0]["rows"] == [151, 200]
    d = load_measured(spec(path, split={"by": "time", "validation": {"fraction": 0.25}}))
    cut = 3.98 - 0.25 * 3.98
    np.testing.assert_array_equal(d.validation[0].t[0], c["t"][c["t"] >= cut])
    d = load_measured(spec(path, split={"by": "time", "validation": {"time": 1.0}}))
    assert d.validation[0].t[0, 0] == 1.0
    with pytest.raises(ValueError, match=r"leaves no validation data"):
        load_measured(spec(path, split={"by": "time", "validation": 10.0}))
    with pytest.raises(ValueError, match=r"split.by must be"):
        load_measured(spec(path, split={"validation": 1.0}))


def test_split_by_time_cuts_every_segment(tmp_path):
    path = _five_runs(tmp_path)  # five runs of 0 .. 1.9 s
    d = load_measured(spec(path, trajectory="run", split={"by": "time", "validation": 1.5}))
    assert len(d.train) == len(d.validation) == 5
    assert all(tr.n_samples == 15 for tr in d.train)
    assert all(v.n_samples == 5 for v in d.validation)


def test_resample_jittered_time_against_the_known_signal(tmp_path):
    rng = np.random.default_rng(3)
    dt = 0.01
    t = np.arange(400) * dt + rng.uniform(-0.3, 0.3, 400) * dt  # ±30 % jitter
    th, dth = pendulum(t)
    volt = np.where(t < 2.0, 0.0, 1.0)  # one step: linear interpolation, no ringing
    path = write_csv(tmp_path / "j.csv", {"t": t, "th": th, "dth": dth, "volt": volt})
    d = load_measured(spec(path, velocities=["dth"], inputs=["volt"], resample="auto"))
    rec = d.source["resample"]
    assert rec["done"] and rec["dt"] == pytest.approx(np.median(np.diff(t)))
    tr = d.train[0]
    grid = tr.t[0]
    np.testing.assert_allclose(np.diff(grid), rec["dt"], rtol=1e-9)
    assert grid[0] == t[0] and grid[-1] <= t[-1] < grid[-1] + rec["dt"]
    true_q, true_qd = pendulum(grid)
    np.testing.assert_allclose(tr.q[0, :, 0], true_q, atol=2e-4)
    np.testing.assert_allclose(tr.qd[0, :, 0], true_qd, atol=5e-3)
    u = tr.u[0, :, 0]
    assert set(u[(grid < 1.95) | (grid > 2.05)]) <= {0.0, 1.0}
    assert u.min() >= 0.0 and u.max() <= 1.0  # no overshoot at the switch
    # the segment still names the file rows it came from
    assert d.source["train"][0]["rows"] == [1, 400]


def test_resample_auto_keeps_uniform_stamps_and_fixed_dt_resamples(swing):
    path, c = swing
    d = load_measured(spec(path, resample="auto"))
    assert not d.source["resample"]["done"]
    np.testing.assert_array_equal(d.train[0].t[0], c["t"])
    d = load_measured(spec(path, resample=0.05))
    np.testing.assert_allclose(d.train[0].t[0], np.arange(80) * 0.05, atol=1e-12)
    np.testing.assert_allclose(d.train[0].q[0, :, 0], pendulum(d.train[0].t[0])[0], atol=2e-3)
    with pytest.raises(ValueError, match="resample"):
        load_measured(spec(path, resample="cubic"))


def test_downsample_is_a_stride_per_segment(tmp_path):
    path = _five_runs(tmp_path)
    d = load_measured(spec(path, trajectory="run", downsample=3))
    for tr in d.train:
        np.testing.assert_allclose(tr.t[0], np.arange(0, 20, 3) / 10.0)
    assert d.source["downsample"] == 3
    with pytest.raises(ValueError, match="downsample"):
        load_measured(spec(path, downsample=0))


def test_template_config_documents_every_key_and_loads(swing, tmp_path):
    template = OmegaConf.load(CONF / "measured.yaml")
    assert set(template) == SPEC_KEYS
    assert OmegaConf.is_missing(template, "path")
    path, _ = swing
    cfg = OmegaConf.merge(template, {"path": str(path), "coordinates": ["th"]})
    d = load_measured(OmegaConf.to_container(cfg))
    # the template's split holds out validation data: one file, so its last 25 % of time
    assert d.train[0].n_samples == 150 and d.validation[0].n_samples == 50
    # a DictConfig itself is accepted too (its lists are Sequences)
    assert load_measured(cfg).train[0].n_samples == 150


def test_unknown_key_is_an_error(swing):
    with pytest.raises(ValueError, match=r"unknown keys \['angle'\]"):
        load_measured(spec(swing[0], angle=["th"]))


# --------------------------------------------------------------------------- errors


def test_missing_file(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.csv: data file does not exist"):
        load_measured(spec(tmp_path / "nope.csv"))


def test_empty_files(tmp_path):
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match=r"empty\.csv: file is empty"):
        load_measured(spec(tmp_path / "empty.csv"))
    (tmp_path / "head.csv").write_text("t,th\n\n")
    with pytest.raises(ValueError, match=r"head\.csv: file has a header but no data rows"):
        load_measured(spec(tmp_path / "head.csv"))
    np.savez(tmp_path / "none.npz")
    with pytest.raises(ValueError, match=r"none\.npz: file is empty"):
        load_measured(spec(tmp_path / "none.npz"))
    write_npz(tmp_path / "zero.npz", {"t": np.zeros(0), "th": np.zeros(0)})
    with pytest.raises(ValueError, match=r"zero\.npz: file is empty"):
        load_measured(spec(tmp_path / "zero.npz"))


def test_unknown_file_type(tmp_path):
    (tmp_path / "d.xlsx").write_text("t,th\n0,1\n")
    with pytest.raises(ValueError, match=r"d\.xlsx: unknown file type '\.xlsx'"):
        load_measured(spec(tmp_path / "d.xlsx"))
    (tmp_path / "bad.npz").write_text("not a zip")
    with pytest.raises(ValueError, match=r"bad\.npz: cannot be read as an NPZ"):
        load_measured(spec(tmp_path / "bad.npz"))


def test_missing_column_lists_the_available_ones(swing, tmp_path):
    with pytest.raises(ValueError, match=r"swing\.csv: missing column\(s\) \['theta'\]; the "
                                         r"file has \['t', 'th', 'dth', 'volt'\]"):
        load_measured(spec(swing[0], coordinates=["theta"]))
    p = write_npz(tmp_path / "m.npz", {"t": np.arange(3.0), "x": np.arange(3.0)})
    with pytest.raises(ValueError, match=r"m\.npz: missing array\(s\) \['th'\]; the file has "
                                         r"\['t', 'x'\]"):
        load_measured(spec(p))


def test_non_numeric_value_names_file_column_and_row(tmp_path):
    p = tmp_path / "txt.csv"
    p.write_text("t,th\n0,1.0\n0.1,abc\n0.2,3\n")
    with pytest.raises(ValueError, match=r"txt\.csv: column 'th', data row 2 \(1-based, header "
                                         r"not counted; file line 3\) holds 'abc'"):
        load_measured(spec(p))
    p.write_text("t,th\n0,1.0\n,2\n")
    with pytest.raises(ValueError, match=r"column 't', data row 2 .* is empty"):
        load_measured(spec(p))
    q = write_npz(tmp_path / "s.npz", {"t": np.array(["0", "1", "x"]), "th": np.zeros(3)})
    with pytest.raises(ValueError, match=r"s\.npz: array 't', row 3 \(1-based; array index 2\) "
                                         r"holds 'x'"):
        load_measured(spec(q))


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_or_inf_names_file_column_and_row(tmp_path, bad):
    p = tmp_path / "n.csv"
    p.write_text(f"t,th,dth\n0,1,0\n0.1,1,0\n0.2,1,{bad}\n")
    with pytest.raises(ValueError, match=rf"n\.csv: column 'dth', {row(3)}.*NaN and inf"):
        load_measured(spec(p, velocities=["dth"]))


def test_non_increasing_or_duplicate_time(tmp_path):
    p = tmp_path / "time.csv"
    p.write_text("t,th\n0,1\n0.1,1\n0.1,1\n0.3,1\n")
    with pytest.raises(ValueError, match=rf"time\.csv: column 't', {row(3)}.*duplicates the "
                                         r"previous row's 0\.1"):
        load_measured(spec(p))
    p.write_text("t,th\n0,1\n0.1,1\n0.2,1\n0.15,1\n")
    with pytest.raises(ValueError, match=rf"column 't', {row(4)}.*is below the previous"):
        load_measured(spec(p))


def test_mismatched_npz_lengths(tmp_path):
    p = write_npz(tmp_path / "len.npz", {"t": np.arange(5.0), "th": np.arange(4.0)})
    with pytest.raises(ValueError, match=r"len\.npz: arrays have mismatched lengths "
                                         r"\{'t': 5, 'th': 4\}"):
        load_measured(spec(p))


def test_ragged_csv_row(tmp_path):
    p = tmp_path / "rag.csv"
    p.write_text("t,th\n0,1\n0.1\n")
    with pytest.raises(ValueError, match=r"rag\.csv: data row 2 .*file line 3\) has 1 fields"):
        load_measured(spec(p))


def test_segment_too_short_names_file_and_rows(tmp_path):
    t = np.arange(40) / 10.0
    k = np.repeat([0, 1], [25, 15])  # trajectory 0: 2.4 s, trajectory 1: 1.4 s
    path = write_csv(tmp_path / "short.csv", {"t": t, "th": t, "k": k})
    with pytest.raises(ValueError, match=r"short\.csv: segment at data rows 26-40 \(1-based, "
                                         r"header not counted\), trajectory '1' \(train\) is too "
                                         r"short: 15 sample\(s\), 1\.4 s.*derivative_window"):
        load_measured(spec(path, trajectory="k", derivative_window=2.0))
    with pytest.raises(ValueError, match=r"data rows 1-25 .*trajectory '0'"):
        load_measured(spec(path, trajectory="k", min_duration=3.0, derivative_window=0.5))
    with pytest.raises(ValueError, match=r"data rows 40-40 .*\(validation\).* 1 sample"):
        load_measured(spec(path, split={"by": "time", "validation": 3.9}))
    assert len(load_measured(spec(path, trajectory="k", derivative_window=1.3)).train) == 2


# --------------------------------------------------------------------------- properties

POOL = ["a", "b", "x", "y", "theta", "phi", "cart", "volt", "alpha", "z1", "z2", "q_3"]


@st.composite
def tables(draw):
    """A valid table: random names, column order, trajectories and lengths; values from a
    drawn seed. Returns (columns, order, spec-without-path, lengths)."""
    n_q = draw(st.integers(1, 3))
    n_u = draw(st.integers(0, 2))
    with_qd = draw(st.booleans())
    n_names = n_q * (2 if with_qd else 1) + n_u
    names = draw(st.lists(st.sampled_from(POOL), min_size=n_names, max_size=n_names,
                          unique=True))
    coords, rest = names[:n_q], names[n_q:]
    vels, inputs = (rest[:n_q], rest[n_q:]) if with_qd else (None, rest)
    lengths = draw(st.lists(st.integers(2, 12), min_size=1, max_size=4))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = np.concatenate([rng.uniform(-5, 5) + np.cumsum(rng.uniform(1e-3, 2.0, n))
                        for n in lengths])  # each trajectory restarts anywhere
    cols = {"time": t, "traj": np.repeat(np.arange(len(lengths)), lengths),
            "junk": np.array(["n/a"] * len(t))}  # unused columns are not checked
    for c in [*coords, *(vels or []), *inputs]:
        cols[c] = rng.normal(0, 10, len(t)) * 10.0 ** rng.integers(-6, 6)
    order = draw(st.permutations(list(cols)))
    s = {"time": "time", "coordinates": coords, "velocities": vels, "inputs": inputs,
         "trajectory": "traj"}
    return cols, order, s, lengths


def _write(tmp_path, cols, order, as_npz):
    if as_npz:
        return write_npz(tmp_path / "h.npz", {c: cols[c] for c in order})
    return write_csv(tmp_path / "h.csv", cols, order)


PROPS = settings(max_examples=30, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])


@PROPS
@given(table=tables(), as_npz=st.booleans())
def test_property_valid_tables_round_trip(tmp_path, table, as_npz):
    cols, order, s, lengths = table
    path = _write(tmp_path, cols, order, as_npz)
    d = load_measured({"path": str(path), **s})
    assert [tr.n_samples for tr in d.train] == lengths
    edges = np.cumsum([0, *lengths])
    for k, tr in enumerate(d.train):
        sl = slice(edges[k], edges[k + 1])
        np.testing.assert_array_equal(tr.t[0], cols["time"][sl])
        for i, c in enumerate(s["coordinates"]):
            np.testing.assert_array_equal(tr.q[0, :, i], cols[c][sl])
        for i, c in enumerate(s["velocities"] or []):
            np.testing.assert_array_equal(tr.qd[0, :, i], cols[c][sl])
        for i, c in enumerate(s["inputs"]):
            np.testing.assert_array_equal(tr.u[0, :, i], cols[c][sl])
        assert d.source["train"][k]["rows"] == [edges[k] + 1, edges[k + 1]]
    assert d.coordinates == tuple(s["coordinates"]) and d.inputs == tuple(s["inputs"])
    json.dumps(d.source)  # the record is plain data, ready for the report


def _location(as_npz, r, col):
    """What a message must hold for 1-based row ``r`` of column ``col``."""
    if as_npz:
        return rf"h\.npz: array '{col}', row {r}\b"
    return rf"h\.csv: column '{col}', {row(r)}"


@PROPS
@given(table=tables(), as_npz=st.booleans(), data=st.data())
def test_property_a_nan_or_inf_is_always_located(tmp_path, table, as_npz, data):
    cols, order, s, _ = table
    numeric = ["time", *s["coordinates"], *(s["velocities"] or []), *s["inputs"]]
    col = data.draw(st.sampled_from(numeric))
    r = data.draw(st.integers(0, len(cols["time"]) - 1))
    cols = dict(cols, **{col: cols[col].copy()})
    cols[col][r] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    path = _write(tmp_path, cols, order, as_npz)
    with pytest.raises(ValueError, match=_location(as_npz, r + 1, col)):
        load_measured({"path": str(path), **s})


@PROPS
@given(table=tables(), as_npz=st.booleans(), data=st.data())
def test_property_a_duplicated_time_stamp_is_always_located(tmp_path, table, as_npz, data):
    cols, order, s, lengths = table
    starts = set(np.cumsum([0, *lengths[:-1]]).tolist())
    r = data.draw(st.sampled_from([i for i in range(len(cols["time"])) if i not in starts]))
    cols = dict(cols, time=cols["time"].copy())
    cols["time"][r] = cols["time"][r - 1]
    path = _write(tmp_path, cols, order, as_npz)
    with pytest.raises(ValueError, match=_location(as_npz, r + 1, "time") + ".*duplicates"):
        load_measured({"path": str(path), **s})


# --------------------------------------------------------------------------- real data

needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data folder {DATA} is missing")


def _config(name: str, **overrides) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"))
    assert cfg["kind"] == "measured" and set(cfg) == SPEC_KEYS
    cfg.update(overrides)
    return cfg


@pytest.fixture
def at_repo_root(monkeypatch):
    monkeypatch.chdir(REPO)  # the configs' paths are relative to the repository root


@needs_data
@pytest.mark.parametrize("name,rows,boundary,n", [("multiarm_single", 55001, 36.668, 1),
                                                  ("multiarm_double", 80001, 69.342, 2)])
def test_multiarm_configs(at_repo_root, name, rows, boundary, n):
    d = load_measured(_config(name))
    assert d.coordinates == ("th1", "th2")[:n] and d.angles == (True,) * n
    (tr,), (va,) = d.train, d.validation
    n_id = int(round(boundary * 1000))  # README: identification rows 0 .. n_id - 1
    assert tr.n_samples == len(range(0, n_id, 10))  # 100 Hz
    assert tr.n_samples + va.n_samples == len(range(0, rows, 10))
    assert tr.t[0, -1] < boundary <= va.t[0, 0]
    np.testing.assert_allclose(np.diff(tr.t[0]), 0.01, atol=1e-9)
    assert tr.qd is None and tr.u is None
    assert np.abs(tr.q).max() < 2.0  # offset −π: swings about 0 (hanging down)
    full = load_measured(_config(name, downsample=1))  # the README's row counts exactly
    assert full.train[0].n_samples == n_id
    assert full.train[0].n_samples + full.validation[0].n_samples == rows
    assert full.source["train"][0]["rows"] == [1, n_id]
    assert full.source["validation"][0]["rows"] == [n_id + 1, rows]


@needs_data
def test_cartpole_config(at_repo_root):
    d = load_measured(_config("cartpole_real"))
    assert d.coordinates == ("x", "theta") and d.angles == (False, True) and d.inputs == ("force",)
    rec = d.source["resample"]
    assert rec["done"] and rec["dt"] == pytest.approx(0.015, abs=5e-4)
    (tr,), (va,) = d.train, d.validation
    assert 3.9 <= tr.t[0, 0] < 4.0 and tr.t[0, -1] < 22.0 <= va.t[0, 0] and va.t[0, -1] <= 26.8
    for part in (tr, va):
        np.testing.assert_allclose(np.diff(part.t[0]), rec["dt"], rtol=1e-9)
        assert np.abs(part.u).max() <= 15.0
        assert np.isin(part.u, [-15.0, 0.0, 15.0]).mean() > 0.8  # linear only at switches
    assert tr.n_samples + va.n_samples == pytest.approx((26.8 - 3.9) / rec["dt"], abs=2)
    q = np.concatenate([tr.q[0], va.q[0]])
    assert np.abs(np.diff(q[:, 1])).max() < PI  # unwrapped
    # the whole file: 2066 rows, non-uniform, the pole spun over the top ~15.9 turns
    raw = load_measured(_config("cartpole_real", windows=None, resample=None, split=None))
    (whole,) = raw.train
    assert whole.n_samples == 2066 and raw.source["train"][0]["rows"] == [1, 2066]
    assert raw.source["resample"]["max_relative_step_deviation"] > 0.5
    assert np.ptp(whole.q[0, :, 1]) > 2 * PI * 15
    assert whole.q[0, 0, 1] == 0.0  # at rest, hanging: π in the file, 0 after the offset
