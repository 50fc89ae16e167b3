"""Recordings a user brings (kind: recordings): formats, unit conversion, resampling, checks, the dataset."""

from __future__ import annotations

import json
import math
import re
import sys

import numpy as np
import pytest

from motorsweep.data import dataset_config, ensure_dataset
from motorsweep.data.recordings import load_recording
from motorsweep.data.store import DatasetError
from motorsweep.signals import CHANNELS

T_NOM = 25.0
TWO_PI = 2.0 * math.pi

# Odd column names and units, as a test bench writes them: speed in electrical Hz, torque in % of Tn,
# time in ms, the torque meter on its own (slower) time base.
COLUMNS = {
    "u_d": {"column": "Ud (V)"},
    "u_q": {"column": "Uq (V)"},
    "i_d": {"column": "Id/A"},
    "i_q": {"column": "Iq/A"},
    "omega_r": {"column": "n [Hz]", "scale": TWO_PI},
    "omega_s": {"column": "fs [Hz]", "scale": TWO_PI},
    "torque": {"column": "M [%]", "scale": T_NOM / 100.0, "time": "t_M [ms]"},
}
SOURCE = {
    "u_d": "Ud (V)",
    "u_q": "Uq (V)",
    "i_d": "Id/A",
    "i_q": "Iq/A",
    "omega_r": "n [Hz]",
    "omega_s": "fs [Hz]",
    "torque": "M [%]",
}
TO_RAW = {"omega_r": 1 / TWO_PI, "omega_s": 1 / TWO_PI, "torque": 100.0 / T_NOM}


def truth(ch: str, t: np.ndarray) -> np.ndarray:
    """Smooth signals in stored units (V, A, electrical rad/s, N*m)."""
    k = CHANNELS.index(ch)
    return (10.0 + 5 * k) * np.sin(TWO_PI * (0.7 + 0.1 * k) * t + k) + 3.0 * k


def raw_columns(rate_hz=500.0, torque_rate_hz=100.0, duration_s=2.0) -> dict[str, np.ndarray]:
    """Columns of one file: main time base at rate_hz (ms), torque on its own at torque_rate_hz (ms)."""
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    tm = np.arange(int(duration_s * torque_rate_hz)) / torque_rate_hz
    cols = {"Zeit [ms]": t * 1000.0}
    for ch, name in SOURCE.items():
        cols[name] = truth(ch, tm if ch == "torque" else t) * TO_RAW.get(ch, 1.0)
    cols["t_M [ms]"] = tm * 1000.0
    return cols


def write_csv(path, cols):
    names = list(cols)
    n = max(len(v) for v in cols.values())
    with open(path, "w") as f:
        f.write(",".join(f'"{c}"' for c in names) + "\n")
        for r in range(n):  # shorter columns (the torque meter) are padded with empty cells
            f.write(",".join(repr(float(cols[c][r])) if r < len(cols[c]) else "" for c in names) + "\n")


def write_mat(path, cols, struct=None):
    import scipy.io

    # MATLAB variable names: letters, digits, underscores
    mat = {_mat_name(k): np.asarray(v).reshape(-1, 1) for k, v in cols.items()}
    scipy.io.savemat(path, {struct: mat} if struct else mat)


def _mat_name(c: str) -> str:
    return re.sub(r"\W+", "_", c).strip("_")


def write_parquet(path, cols):
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = max(len(v) for v in cols.values())
    arrays = {k: pa.array(list(v) + [None] * (n - len(v)), type=pa.float64()) for k, v in cols.items()}
    pq.write_table(pa.table(arrays), path)


def config(folder, **over):
    cfg = {
        "kind": "recordings",
        "name": "rec",
        "path": str(folder),
        "glob": "*",
        "sample_rate_hz": 500.0,
        "time_column": "Zeit [ms]",
        "time_scale": 1e-3,
        "columns": COLUMNS,
    }
    cfg.update(over)
    return dataset_config(cfg)


def mat_config(folder, **over):
    cols = {ch: {**v, "column": _mat_name(v["column"])} for ch, v in COLUMNS.items()}
    cols["torque"]["time"] = "t_M_ms"
    return config(folder, time_column="Zeit_ms", columns=cols, **over)


def check_read_back(arr: np.ndarray, t0: float):
    assert arr.dtype == np.float32 and arr.shape[1] == len(CHANNELS)
    grid = t0 + np.arange(len(arr)) / 250.0
    # overlap of the 500 Hz main base (to 1.998 s) and the 100 Hz torque base (to 1.99 s)
    assert t0 == 0.0 and len(arr) == int(1.99 * 250) + 1
    for ch in SOURCE:
        want = truth(ch, grid)
        tol = 2e-3 * np.abs(want).max()  # linear interpolation of the 100 Hz torque: ~5e-4 relative
        np.testing.assert_allclose(arr[:, CHANNELS.index(ch)], want, atol=tol, err_msg=ch)
    # speed_ref / load_ref have no column: copies of the measured speed and torque (refs_fill: copy)
    np.testing.assert_array_equal(arr[:, CHANNELS.index("speed_ref")], arr[:, CHANNELS.index("omega_r")])
    np.testing.assert_array_equal(arr[:, CHANNELS.index("load_ref")], arr[:, CHANNELS.index("torque")])


def test_csv_reads_back_with_units_and_own_time_base(tmp_path):
    write_csv(tmp_path / "run1.csv", raw_columns())
    check_read_back(*load_recording(tmp_path / "run1.csv", config(tmp_path)))


@pytest.mark.parametrize("struct", [None, "rec"])
def test_mat_reads_back_variables_or_struct(tmp_path, struct):
    write_mat(tmp_path / "run1.mat", raw_columns(), struct=struct)
    check_read_back(*load_recording(tmp_path / "run1.mat", mat_config(tmp_path, mat_struct=struct)))


def test_parquet_reads_back(tmp_path):
    write_parquet(tmp_path / "run1.parquet", raw_columns())
    check_read_back(*load_recording(tmp_path / "run1.parquet", config(tmp_path)))


def test_no_time_column_uses_the_declared_rate_and_refs_can_be_zero(tmp_path):
    cols = raw_columns(rate_hz=250.0, torque_rate_hz=250.0)
    del cols["t_M [ms]"], cols["Zeit [ms]"]
    write_csv(tmp_path / "a.csv", cols)
    columns = {**COLUMNS, "torque": {**COLUMNS["torque"], "time": None}}
    arr, _ = load_recording(
        tmp_path / "a.csv",
        config(tmp_path, time_column=None, sample_rate_hz=250.0, columns=columns, refs_fill="zero"),
    )
    t = np.arange(500) / 250.0
    np.testing.assert_allclose(arr[:, CHANNELS.index("torque")], truth("torque", t), atol=1e-4)
    assert not arr[:, CHANNELS.index("speed_ref")].any() and not arr[:, CHANNELS.index("load_ref")].any()


# ---------------------------------------------------------------------------------------------------
# Bad files: an error that names the file and the column


def _bad_csv(tmp_path, name="bad.csv", edit=None):
    cols = raw_columns()
    if edit:
        edit(cols)
    write_csv(tmp_path / name, cols)
    return tmp_path / name


def _nan_at_17(c):
    c["Id/A"][17] = np.nan


def _repeat_time(c):
    c["Zeit [ms]"][42] = c["Zeit [ms]"][41]


@pytest.mark.parametrize(
    "edit, match",
    [
        (
            lambda c: c.pop("Iq/A"),
            r"bad\.csv: no column 'Iq/A' for channel i_q \(dataset.columns.i_q.column\); "
            r"the file's columns are: 'Zeit \[ms\]'",
        ),
        (
            _nan_at_17,
            r"bad\.csv: column 'Id/A' \(i_d\) has 1 NaN, infinite or non-numeric values, the first at "
            r"data row 17 \(line 19 of the file\)",
        ),
        (_repeat_time, r"bad\.csv: time column 'Zeit \[ms\]' does not increase at data row 42 \(line 44 "),
    ],
)
def test_bad_csv_names_file_and_column(tmp_path, edit, match):
    file = _bad_csv(tmp_path, edit=edit)
    with pytest.raises(DatasetError, match=match):
        load_recording(file, config(tmp_path))


def test_a_row_with_missing_cells_is_an_error_not_skipped(tmp_path):
    file = _bad_csv(tmp_path)
    lines = file.read_text().splitlines()
    lines[10] = ",".join(lines[10].split(",")[:3])
    file.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"bad\.csv: rows do not match the header .*Line #11"):
        load_recording(file, config(tmp_path))


def test_a_gap_in_the_time_column_is_an_error(tmp_path):
    def gap(c):
        c["Zeit [ms]"][300:] += 1000.0  # a second missing from the log

    with pytest.raises(
        DatasetError, match=r"bad\.csv: time column 'Zeit \[ms\]' has a gap of 1002 before data row 300"
    ):
        load_recording(_bad_csv(tmp_path, edit=gap), config(tmp_path))


def test_rate_far_from_declared_says_measured_and_declared(tmp_path):
    file = _bad_csv(tmp_path)
    with pytest.raises(
        DatasetError,
        match=r"bad\.csv: time column 'Zeit \[ms\]' gives a sample rate of 500 Hz, "
        r"the config declares 250 Hz",
    ):
        load_recording(file, config(tmp_path, sample_rate_hz=250.0))
    with pytest.raises(DatasetError, match=r"sample rate of 0\.5 Hz.*time_scale=1"):  # ms read as s
        load_recording(file, config(tmp_path, time_scale=1.0))


def test_infinite_value_in_parquet_and_own_time_base_checked(tmp_path):
    cols = raw_columns()
    cols["M [%]"][5] = np.inf
    write_parquet(tmp_path / "inf.parquet", cols)
    with pytest.raises(DatasetError, match=r"inf\.parquet: column 'M \[%\]' \(torque\) has 1 NaN, infinite"):
        load_recording(tmp_path / "inf.parquet", config(tmp_path))
    cols = raw_columns()
    cols["t_M [ms]"][3] = 0.0
    write_mat(tmp_path / "t.mat", cols)
    with pytest.raises(
        DatasetError, match=r"t\.mat: time column 't_M_ms' \(torque's time\) does not increase"
    ):
        load_recording(tmp_path / "t.mat", mat_config(tmp_path))


def test_empty_files_and_unknown_extension(tmp_path):
    (tmp_path / "zero.csv").write_bytes(b"")
    (tmp_path / "header.csv").write_text('"Zeit [ms]","Id/A"\n')
    (tmp_path / "notes.txt").write_text("hello")
    write_parquet(tmp_path / "none.parquet", {k: np.zeros(0) for k in raw_columns()})
    cfg = config(tmp_path)
    with pytest.raises(DatasetError, match=r"zero\.csv: empty file"):
        load_recording(tmp_path / "zero.csv", cfg)
    with pytest.raises(DatasetError, match=r"header\.csv: empty file \(a header, no data rows\)"):
        load_recording(tmp_path / "header.csv", cfg)
    with pytest.raises(DatasetError, match=r"none\.parquet: empty file"):
        load_recording(tmp_path / "none.parquet", cfg)
    with pytest.raises(
        DatasetError,
        match=r"notes\.txt: unknown extension '\.txt'; motorsweep reads \.mat, "
        r"\.csv, \.parquet",
    ):
        load_recording(tmp_path / "notes.txt", cfg)


def test_a_csv_that_is_not_utf8_text_names_the_file(tmp_path):
    good = _bad_csv(tmp_path, name="latin1.csv")
    text = good.read_text().replace("Id/A", "Id·A")  # a header cell saved in Latin-1
    good.write_bytes(text.encode("latin-1"))
    (tmp_path / "packed.csv").write_bytes(b"PK\x03\x04\xa4\x00" + bytes(range(256)) * 4)  # a zip, renamed
    for name in ("latin1.csv", "packed.csv"):
        with pytest.raises(DatasetError, match=rf"{name.replace('.', '[.]')}: not UTF-8 text \(byte \d+"):
            load_recording(tmp_path / name, config(tmp_path))


def test_missing_pyarrow_names_the_extra(tmp_path, monkeypatch):
    write_parquet(tmp_path / "a.parquet", raw_columns())
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)  # import pyarrow.parquet -> ImportError
    with pytest.raises(DatasetError, match=r"pip install motorsweep\[parquet\]"):
        load_recording(tmp_path / "a.parquet", config(tmp_path))


def test_a_bad_file_stops_the_import_and_nothing_is_written(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    write_csv(folder / "good.csv", raw_columns())
    _bad_csv(folder, "late.csv", edit=_nan_at_17)
    with pytest.raises(DatasetError, match=r"late\.csv: column 'Id/A'"):
        ensure_dataset(config(folder), root=tmp_path / "home", progress=False)
    assert not list((tmp_path / "home" / "data").glob("rec-*"))
    with pytest.raises(DatasetError, match=r"no file in .* matches dataset.glob='\*\.mat'"):
        ensure_dataset(config(folder, glob="*.mat"), root=tmp_path / "home", progress=False)


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(DatasetError, match=r"dataset.columns.i_q.column"):
        config(tmp_path, columns={"i_q": {"column": None}})
    with pytest.raises(DatasetError, match=r"dataset.columns has \['rpm'\]"):
        config(tmp_path, columns={"rpm": {"column": "x"}})
    with pytest.raises(DatasetError, match=r"dataset.split"):
        config(tmp_path, split={"finetune": 0.5, "test": 0.6})


# ---------------------------------------------------------------------------------------------------
# The dataset


def test_import_writes_a_dataset_keyed_by_the_files_content(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    # one column map for all files (the .mat tests above need MATLAB-safe names: their own config)
    write_csv(folder / "r0.csv", raw_columns())
    write_parquet(folder / "r2.parquet", raw_columns())
    write_csv(folder / "r3.csv", raw_columns())
    cfg = config(folder)
    ds = ensure_dataset(cfg, root=tmp_path / "home", progress=False)
    m = ds.manifest
    assert m["kind"] == "recordings" and m["source"]["folder"] == str(folder)
    assert [f["name"] for f in m["source"]["files"]] == ["r0.csv", "r2.parquet", "r3.csv"]
    assert all(len(f["sha256"]) == 64 for f in m["source"]["files"])
    # 3 files: 1 fine-tune (train + its val tail), 2 test; every stored array has the 9 channels
    assert [len(ds.experiment_ids(s)) for s in ("train", "val", "test")] == [1, 1, 2]
    (train,), (val,) = ds.experiment_ids("train"), ds.experiment_ids("val")
    assert ds.experiment(train)["source_file"] == ds.experiment(val)["source_file"]
    n = ds.experiment(train)["n_samples"] + ds.experiment(val)["n_samples"]
    assert n == ds.experiment(ds.experiment_ids("test")[0])["n_samples"] == 498
    assert ds.load(val).shape == (ds.experiment(val)["n_samples"], len(CHANNELS))
    assert ensure_dataset(cfg, root=tmp_path / "home", progress=False).path == ds.path  # found again
    # a changed file makes a new dataset
    cols = raw_columns()
    cols["Id/A"] = cols["Id/A"] + 0.5
    write_csv(folder / "r3.csv", cols)
    ds2 = ensure_dataset(cfg, root=tmp_path / "home", progress=False)
    assert ds2.path != ds.path
    sha = {f["name"]: f["sha256"] for f in ds2.manifest["source"]["files"]}
    assert sha["r3.csv"] != {f["name"]: f["sha256"] for f in m["source"]["files"]}["r3.csv"]
    json.dumps(ds2.manifest)  # plain JSON


def test_a_sensor_dataset_exported_to_csv_imports_back(tmp_path):
    sens = ensure_dataset(
        dataset_config(
            {
                "kind": "sensor",
                "name": "s",
                "n_experiments": 2,
                "duration_s": 2.0,
                "split": {"val_tail": 0.0, "finetune": 0.5, "test": 0.5},
            }
        ),
        root=tmp_path / "home",
        progress=False,
    )
    folder = tmp_path / "export"
    folder.mkdir()
    for e in sens.experiment_ids():
        x = np.asarray(sens.load(e), dtype=np.float64)
        t_ms = np.arange(len(x)) * 4.0
        cols = {"t [ms]": t_ms, **{c: x[:, k] for k, c in enumerate(CHANNELS)}}
        write_csv(folder / f"{e}.csv", cols)
    cols = {c: {"column": c} for c in CHANNELS}
    rec = ensure_dataset(
        dataset_config(
            {
                "kind": "recordings",
                "name": "r",
                "path": str(folder),
                "glob": "*.csv",
                "time_column": "t [ms]",
                "time_scale": 1e-3,
                "columns": cols,
                "split": {"val_tail": 0.0, "finetune": 0.5, "test": 0.5},
            }
        ),
        root=tmp_path / "home",
        progress=False,
    )
    assert [rec.experiment(e)["source_file"] for e in rec.experiment_ids()] == ["exp0000.csv", "exp0001.csv"]
    for a, b in zip(sens.experiment_ids(), rec.experiment_ids(), strict=True):
        np.testing.assert_array_equal(rec.load(b), sens.load(a))  # float32 -> repr -> float32 is exact


def test_a_recording_too_short_for_the_run_is_named_before_a_run_opens(tmp_path):
    from conftest import compose_run
    from motorsweep.config import typed
    from motorsweep.train.job import check_dataset_fits

    folder = tmp_path / "in"
    folder.mkdir()
    for name, seconds in (("r0.csv", 2.0), ("r1.csv", 0.12), ("r2.csv", 2.0)):
        write_csv(folder / name, raw_columns(duration_s=seconds))
    ds = ensure_dataset(config(folder), root=tmp_path / "home", progress=False)
    # r1 is ~30 samples: in the fine-tune split it cannot hold W = 50, in the test split it is too short
    # to score with eval.margin=20 (more than 40 samples); either way the file is named
    named = r"experiment \S+ \(from r1\.csv\) of the \w+ split has \d+ samples"
    with pytest.raises(DatasetError, match=named):
        check_dataset_fits(typed(compose_run(["model=ffnn_shallow", "window=50", "eval.margin=20"])), ds)
    check_dataset_fits(typed(compose_run(["model=ffnn_shallow", "window=5", "eval.margin=2"])), ds)

    one = tmp_path / "one"
    one.mkdir()
    write_csv(one / "r0.csv", raw_columns())
    ds = ensure_dataset(config(one), root=tmp_path / "home", progress=False)
    assert not ds.experiment_ids("test")  # one file: the fine-tune split only
    scoring = typed(compose_run(["model=ffnn_shallow", "window=20", "mode=evaluate", "init_from=abc",
                                 "eval.splits=[test]"]))  # fmt: skip
    nothing = r"has no test experiments, so eval.splits=\['test'\] scores nothing"
    with pytest.raises(DatasetError, match=nothing):
        check_dataset_fits(scoring, ds)
