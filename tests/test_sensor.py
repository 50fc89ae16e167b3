"""The sensor-domain surrogate (kind: sensor): every stage does what it claims, and can be switched off."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from motorsweep import sim
from motorsweep.data import dataset_config, ensure_dataset, load_dataset_config
from motorsweep.data.sensor import (
    STAGES,
    abc_to_dq,
    apply_sensors,
    chain_sim_config,
    dq_to_abc,
    log_duration_s,
    measure,
    real_motor,
    references,
    simulate_plant,
    to_log,
)
from motorsweep.data.store import DatasetConfigError
from motorsweep.signals import CHANNELS
from motorsweep.sim.kernel import A_RR, A_RS, A_TEMP, A_THETA

pytest_plugins = ["data_fixtures"]  # data_cli (tests/data_fixtures.py)

C = {c: CHANNELS.index(c) for c in CHANNELS}
SENSOR_STAGES = ("current_sensors", "current_noise", "current_adc", "speed_encoder", "torque", "spikes")


def _merge(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def only(*stages: str, **over):
    """A short sensor config with only `stages` on (of thermal, dead_time and the sensor stages); the
    real motor's mismatch stays on unless over says otherwise."""
    base = {
        "kind": "sensor",
        "name": "sens",
        "n_experiments": 1,
        "duration_s": 6.0,
        "split": {"val_tail": 0.0},
        "thermal": {"enabled": "thermal" in stages},
        "dead_time": {"enabled": "dead_time" in stages},
        "sensors": {s: {"enabled": s in stages} for s in SENSOR_STAGES},
        # one steady operating point: 25 Hz, 60 % load
        "operating": {
            "n_sweeps": 0,
            "speed_min_hz": 25.0,
            "speed_max_hz": 25.0,
            "load_levels": [0.6],
            "start_ramp_s": 1.0,
            "load_ramp_s": 0.5,
        },
    }
    return dataset_config(_merge(base, over))


def steady(x: np.ndarray) -> slice:
    return slice(len(x) // 2, len(x))  # after the start ramp and the load step have settled


def test_stages_are_named_in_their_fixed_order():
    assert STAGES == ("motor", "thermal", "dead_time", *SENSOR_STAGES)
    cfg = load_dataset_config("sensor")
    assert cfg.n_experiments * cfg.duration_s == 1200.0 and cfg.split.finetune == 0.2
    assert all(getattr(cfg.sensors, s).enabled for s in SENSOR_STAGES)


def test_every_stage_off_equals_the_clean_simulation_of_the_same_motor(tmp_path):
    cfg = only(
        n_experiments=2,
        operating={"n_sweeps": 1, "load_levels": [0.0, 1.0]},
        split={"finetune": 0.5, "test": 0.5},
    )
    ds = ensure_dataset(cfg, root=tmp_path, progress=False)
    motor = real_motor(cfg)
    nominal = sim.sim_config({}).motor
    assert motor.Rs != nominal.Rs and motor.J != nominal.J and motor.friction_coulomb > 0  # a different motor
    clean = sim.simulate(  # instantaneous 4-kHz values, logged as 4-ms means
        chain_sim_config(cfg),
        [ds.experiment(e)["seed"] for e in ds.experiment_ids()],
        log_duration_s(cfg),
        motors=[motor, motor],
        references=[references(cfg, 0), references(cfg, 1)],
    )
    for k, e in enumerate(ds.experiment_ids()):
        np.testing.assert_array_equal(ds.load(e), to_log(cfg, clean[k]).astype(np.float32))


def test_the_log_holds_4ms_averages_like_the_simulators_datasets():
    """The chain's samples are logged as the simulator logs: means over each 4-ms interval. The same
    motor and references through the simulator's own averaging (trapezoid over its RK4 steps) give
    nearly the same rows; instantaneous samples (logging.mode sample) differ where the signals move
    (the start ramp, the load step: in steady state the dq signals of the nominal motor are flat)."""
    cfg = only(motor={"enabled": False})
    x, aux = _chain(cfg)
    y = apply_sensors(cfg, x, aux, 0)
    assert len(y) == len(x) // 16 == 1500
    averaged = sim.simulate(sim.sim_config(cfg.sim), [0], 6.0, references=[references(cfg, 0)])[0]
    sampled = to_log(only(motor={"enabled": False}, sim={"logging": {"mode": "sample"}}), x)
    for ch in ("u_d", "u_q", "i_d", "i_q", "omega_r", "omega_s", "torque"):
        d_avg = np.abs(y[:, C[ch]] - averaged[:, C[ch]]).max()
        d_smp = np.abs(sampled[:, C[ch]] - averaged[:, C[ch]]).max()
        assert d_avg < 0.1 * d_smp, (ch, d_avg, d_smp)


def test_same_seed_same_bytes_and_split_by_experiment(tmp_path):
    cfg = {"kind": "sensor", "name": "sens", "n_experiments": 5, "duration_s": 3.0}
    a = ensure_dataset(dataset_config(cfg), root=tmp_path / "a", progress=False)
    b = ensure_dataset(dataset_config(cfg), root=tmp_path / "b", progress=False)
    sha = [e["sha256"] for e in a.manifest["experiments"]]
    assert sha == [e["sha256"] for e in b.manifest["experiments"]]
    c = ensure_dataset(dataset_config({**cfg, "seed": 1}), root=tmp_path / "c", progress=False)
    assert c.path.name != a.path.name and sha != [e["sha256"] for e in c.manifest["experiments"]]
    # 5 conditions: 1 fine-tune (train + its last 20 % as val), 4 test
    assert [len(a.experiment_ids(s)) for s in ("train", "val", "test")] == [1, 1, 4]
    (tr,), (va,) = a.experiment_ids("train"), a.experiment_ids("val")
    assert a.experiment(tr)["condition"] == a.experiment(va)["condition"]
    assert a.experiment(tr)["n_samples"] == 600 and a.experiment(va)["n_samples"] == 150
    assert a.manifest["kind"] == "sensor" and a.manifest["source"]["stages"] == list(STAGES)


def _chain(cfg):
    out, aux = simulate_plant(cfg)
    return out[0], aux[0]


def test_quantisation_step_is_visible_in_the_phase_currents():
    cfg = only("current_adc")
    x, aux = _chain(cfg)
    abc = {}
    m = measure(cfg, x, aux, 0, phase_currents=abc)  # the measured 4-kHz samples
    q = 60.0 / 4096
    # the three phase currents sit on the ADC's grid ...
    steps = abc["abc"] / q
    assert np.abs(steps - np.round(steps)).max() < 1e-9
    assert len(np.unique(np.round(steps[:, 0]))) > 100  # many levels, all on the grid
    # ... and they are what the stored dq currents are made of: back in abc with the drive's angle they
    # return, less their zero-sequence part (the mean of the three quantisation errors, which dq drops)
    back = dq_to_abc(m[:, C["i_d"]], m[:, C["i_q"]], aux[:, A_THETA])
    np.testing.assert_allclose(back, abc["abc"] - abc["abc"].mean(axis=1, keepdims=True), atol=1e-9)
    # and the quantisation error is within a step (dq is a rotation of abc: |error| <= q) ...
    assert np.abs(m[:, C["i_d"]] - x[:, C["i_d"]]).max() <= q + 1e-6
    assert not np.array_equal(m[:, C["i_d"]], x[:, C["i_d"]])
    # ... in the log too, where the mean of 16 samples' errors is smaller than one sample's
    y, lx = apply_sensors(cfg, x, aux, 0), to_log(cfg, x)
    np.testing.assert_allclose(y, to_log(cfg, m), atol=1e-5)
    assert np.abs(y[:, C["i_d"]] - lx[:, C["i_d"]]).max() <= q
    assert (y[:, C["i_d"]] - lx[:, C["i_d"]]).std() < 0.5 * (m[:, C["i_d"]] - x[:, C["i_d"]]).std()


def test_offsets_show_up_as_ripple_at_the_stator_frequency():
    off = [0.3, -0.2, 0.05]
    cfg = only("current_sensors", sensors={"current_sensors": {"gains": [0, 0, 0], "offsets_a": off}})
    x, aux = _chain(cfg)
    y, lx = apply_sensors(cfg, x, aux, 0), to_log(cfg, x)
    s = steady(y)
    r = y[s, C["i_d"]] - lx[s, C["i_d"]]
    spec = np.abs(np.fft.rfft(r - r.mean()))
    f = np.fft.rfftfreq(len(r), 1 / 250.0)
    f_s = lx[s, C["omega_s"]].mean() / (2 * math.pi)
    assert abs(f[np.argmax(spec)] - f_s) <= 2 * (f[1] - f[0]), (f[np.argmax(spec)], f_s)
    # amplitude: the offsets' space vector, rotating in dq, through the 4-ms mean (a sinc at f_s)
    o_al, o_be = abc_to_dq(np.array([off]), np.zeros(1))
    amp = math.hypot(o_al[0], o_be[0]) * np.sinc(f_s * 0.004)
    assert r.std() == pytest.approx(amp / math.sqrt(2), rel=0.05)


def test_gain_error_scales_amplitude():
    cfg = only("current_sensors", sensors={"current_sensors": {"gains": [0.05] * 3, "offsets_a": [0] * 3}})
    x, aux = _chain(cfg)
    y, lx = apply_sensors(cfg, x, aux, 0), to_log(cfg, x)
    for ch in ("i_d", "i_q"):
        np.testing.assert_allclose(y[:, C[ch]], 1.05 * lx[:, C[ch]], rtol=1e-5, atol=1e-5)


def test_current_noise_has_its_sigma_in_dq():
    cfg = only("current_noise", sensors={"current_noise": {"sigma_a": 0.2}})
    x, aux = _chain(cfg)
    r = measure(cfg, x, aux, 0)[:, C["i_q"]] - x[:, C["i_q"]]
    assert r.std() == pytest.approx(0.2 * math.sqrt(2 / 3), rel=0.02)  # amplitude-invariant Clarke
    r_log = apply_sensors(cfg, x, aux, 0)[:, C["i_q"]] - to_log(cfg, x)[:, C["i_q"]]
    assert r_log.std() == pytest.approx(0.2 * math.sqrt(2 / 3) / 4, rel=0.06)  # a mean of 16 samples


def test_speed_encoder_quantises_the_speed():
    cfg = only("speed_encoder", sensors={"speed_encoder": {"noise_rad_s": 0.0, "counts_per_rev": 1024}})
    x, aux = _chain(cfg)
    w = apply_sensors(cfg, x, aux, 0)[:, C["omega_r"]].astype(float)
    step = 2 * math.pi / 1024 * 250.0 * 2  # the mean of 16 count differences: counts per 4 ms (2 pole pairs)
    k = w[1:] / step
    assert np.abs(k - np.round(k)).max() < 1e-3 and len(np.unique(np.round(k))) >= 2
    s = steady(w)
    assert w[s].mean() == pytest.approx(to_log(cfg, x)[s, C["omega_r"]].mean(), abs=step / 20)


def test_torque_estimate_uses_the_nominal_model_and_meter_has_offset():
    cfg = only("torque", motor={"enabled": False})
    x, aux = _chain(cfg)
    lx = to_log(cfg, x)
    s = steady(lx)
    est = apply_sensors(cfg, x, aux, 0)[:, C["torque"]]
    assert est[s].mean() == pytest.approx(lx[s, C["torque"]].mean(), abs=0.25)  # nominal motor: close
    mismatched = only("torque")
    xm, auxm = _chain(mismatched)
    est_m = apply_sensors(mismatched, xm, auxm, 0)[:, C["torque"]]
    true_m = to_log(mismatched, xm)[s, C["torque"]].mean()
    assert abs(est_m[s].mean() - true_m) > 0.5  # the drive's model is off
    meter = only(
        "torque", sensors={"torque": {"source": "meter", "meter_offset_nm": 0.7, "meter_noise_nm": 0.0}}
    )
    tm = apply_sensors(meter, x, aux, 0)[:, C["torque"]]
    assert (tm[s] - lx[s, C["torque"]]).mean() == pytest.approx(0.7, abs=0.05)


def test_spikes_are_sparse_and_bounded():
    amp = {"i_d": 4.0, "i_q": 4.0, "omega_r": 20.0, "torque": 8.0}
    cfg = only("spikes", sensors={"spikes": {"probability": 0.01, "amplitude": amp}})
    x, aux = _chain(cfg)
    y, lx = apply_sensors(cfg, x, aux, 0), to_log(cfg, x).astype(np.float32)
    for ch in CHANNELS:
        d = (y[:, C[ch]] - lx[:, C[ch]]).astype(float)
        hit = d != 0
        if ch not in amp:
            assert not hit.any(), ch
            continue
        assert 3 <= hit.sum() <= 35, (ch, hit.sum())  # 1500 logged rows x 1 %
        assert np.abs(d).max() <= amp[ch] * (1 + 1e-5)


def test_thermal_model_raises_resistance_under_load_and_chains_the_session():
    th = {"temp_start_c": 20.0, "temp_ambient_c": 20.0, "tau_s": 15.0, "r_k_per_w": 0.15}
    cfg = only("thermal", n_experiments=2, duration_s=20.0, thermal=th, operating={"load_levels": [1.0]})
    out, aux = simulate_plant(cfg)
    temp = aux[0, :, A_TEMP]
    assert temp[0] == pytest.approx(20.0, abs=0.5) and temp[-1] > 40.0
    assert (np.diff(temp[len(temp) // 4 :]) > -1e-9).all()  # rises (under load) ...
    assert aux[1, -1, A_TEMP] > aux[1, 0, A_TEMP] == pytest.approx(temp[-1], abs=0.5)  # ... on in the next
    m = real_motor(cfg)
    f = 1 + 0.0039 * (aux[0, :, A_TEMP] - 20.0)
    np.testing.assert_allclose(aux[0, :, A_RS], m.Rs * f, rtol=1e-12)
    np.testing.assert_allclose(aux[0, :, A_RR], m.Rr * f, rtol=1e-12)
    # the drive has to push more voltage through a hotter stator: the logged command changes
    cold, _ = simulate_plant(only(n_experiments=1, duration_s=20.0, operating={"load_levels": [1.0]}))
    s = slice(-4000, None)  # the last second at 4 kHz
    assert np.abs(out[0, s, C["u_d"]].mean() - cold[0, s, C["u_d"]].mean()) > 1.0


def test_dead_time_changes_the_plant_but_not_the_logged_command():
    u_dt = 10.0
    on, _ = simulate_plant(only("dead_time", dead_time={"voltage_v": u_dt}))
    off, _ = simulate_plant(only())
    s = steady(on[0])
    x_on, x_off = on[0][s], off[0][s]
    assert not np.array_equal(x_on[:, C["i_d"]], x_off[:, C["i_d"]])  # the plant saw another voltage
    # Same operating point -> the plant needs the same applied voltage, so the *command* (what is logged)
    # carries the dead-time compensation: + (4/pi) U_dt along the current vector (fundamental of the
    # per-phase square wave). Logging the applied voltage would show no shift.
    i = x_on[:, [C["i_d"], C["i_q"]]].mean(axis=0)
    du = (x_on[:, [C["u_d"], C["u_q"]]] - x_off[:, [C["u_d"], C["u_q"]]]).mean(axis=0)
    assert du @ i / np.linalg.norm(i) == pytest.approx(4 / math.pi * u_dt, rel=0.15)


def test_bad_stage_config_names_the_key():
    with pytest.raises(DatasetConfigError, match=r"dataset.sensors.spikes.probabilty"):
        only(sensors={"spikes": {"probabilty": 0.1}})
    with pytest.raises(DatasetConfigError, match=r"dataset.sensors.torque.source='gauge'"):
        only(sensors={"torque": {"source": "gauge"}})
    with pytest.raises(DatasetConfigError, match=r"dataset.motor.j"):
        only(motor={"j": [3.0, 0.5]})


def test_default_operating_conditions_cover_the_papers_range():
    cfg = load_dataset_config("sensor")
    t_nom = 25.0
    speeds, loads = [], []
    for k in range(cfg.n_experiments):
        t_s, v_s, t_l, v_l = references(cfg, k)
        assert t_s[-1] >= cfg.duration_s and t_l[-1] >= cfg.duration_s
        speeds.append(v_s[1:] / (2 * math.pi))
        loads.append(v_l / t_nom)
    fixed = [s[-1] for s in speeds[:8]]
    assert fixed[0] == pytest.approx(10.0) and fixed[-1] == pytest.approx(68.0)
    assert min(speeds[8]) == pytest.approx(10.0) and max(speeds[8]) == pytest.approx(68.0)
    assert max(np.max(v) for v in loads) == pytest.approx(1.2) and min(np.min(v) for v in loads) == 0.0


def test_cli_generates_and_plots_the_sensor_dataset(data_cli, tmp_path):
    """python -m motorsweep.data generate / plot dataset=sensor (the plot is the paper's Figure 1(b))."""
    args = ["dataset=sensor", "dataset.n_experiments=2", "dataset.duration_s=3"]
    gen = data_cli(["generate", *args], tmp_path)
    assert gen.returncode == 0, gen.stderr
    folder = Path(gen.stdout.strip())
    assert folder.is_dir() and json.loads((folder / "manifest.json").read_text())["kind"] == "sensor"
    plot = data_cli(["plot", *args, "seconds=3"], tmp_path)
    assert plot.returncode == 0, plot.stderr
    png = Path(plot.stdout.strip())
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("effects", [{"dead_time_v": 10.0}, {"thermal": True, "thermal_tau_s": 5.0}])
def test_plant_hooks_keep_the_power_balance(effects):
    """With dead-time or thermal drift on, the plant's energy still balances: 1.5 u_applied . i =
    copper loss (at the present resistance) + electromechanical power + d(magnetic energy)/dt."""
    from motorsweep.sim import kernel as K
    from motorsweep.sim.simulate import run_chunk

    cfg = sim.sim_config({})
    _, d = run_chunk(cfg, [11], 10.0, with_diag=True, effects=[sim.PlantEffects(**effects)])
    d = d[0]
    residual = d[K.D_EIN] - d[K.D_ECU] - d[K.D_EMECH] - (d[K.D_WMAG1] - d[K.D_WMAG0])
    assert d[K.D_ECU] > 1e3 and abs(residual) < 1e-6 * (abs(d[K.D_EIN]) + d[K.D_ECU] + abs(d[K.D_EMECH]))
