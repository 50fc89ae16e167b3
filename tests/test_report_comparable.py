"""The report's comparability rule: a table only puts side by side runs scored and trained alike.

Runs are logged into a real SQLite store through MlflowClient (the `Store` of test_report.py) with the
settings tag a real job writes (`config.run_settings` on a configuration composed by Hydra), then the
tables are built and their cells and notes checked.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import compose_run, sqlite_store
from motorsweep import config
from motorsweep.report import load_runs, table2, table3, table4
from motorsweep.report.tables import to_markdown
from test_report import TARGETS, Store, known

DIAG = "encdec_diag_birnn_skip"


def settings(*overrides: str, precision: str = "cpu/fp32", mode: str = "train") -> dict[str, str]:
    """The `motorsweep.settings` tag of a run composed with `overrides`."""
    cfg = compose_run([*overrides, f"mode={mode}"])
    return {"motorsweep.settings": json.dumps(config.run_settings(cfg, precision), default=str)}


def with_steps(metrics: dict[str, float], val: float = 1000.0, test: float = 2000.0) -> dict[str, float]:
    return {**metrics, "val/n_steps": val, "test/n_steps": test}


@pytest.fixture
def store(tmp_path) -> Store:
    return Store(sqlite_store(tmp_path / "mlflow.db"))


def test_table2_leaves_out_runs_scored_with_other_eval_settings_or_steps(store):
    plain = settings()
    for seed in (0, 1, 2):
        tags = settings("eval.margin=50") if seed == 2 else plain
        for t in TARGETS:
            store.run(
                "ffnn_shallow", 20, t, seed, tags=tags, metrics=with_steps(known("ffnn_shallow", 20, t, seed))
            )
    for seed in (0, 1):
        for t in TARGETS:
            test_steps = 1900.0 if (seed, t) == (1, "i_q") else 2000.0
            store.run(
                "rnn_shallow",
                30,
                t,
                seed,
                tags=plain,
                metrics=with_steps(known("rnn_shallow", 30, t, seed), test=test_steps),
            )
    for t in TARGETS:  # a seed logged before runs recorded their settings: left out, not mixed in
        store.run("ffnn_shallow", 20, t, 3, metrics=with_steps(known("ffnn_shallow", 20, t, 3)))
    t2 = table2(load_runs(store.uri).records)
    rows = {row[0]: row for row in t2.rows}

    ffnn = rows["Shallow Feed-Forward"]
    assert ffnn[3] == 2  # seeds 0 and 1 only: seed 2 was scored with another margin
    want = np.mean(
        [np.mean([known("ffnn_shallow", 20, t, s)[f"test/{t}/mae"] for t in TARGETS]) for s in (0, 1)]
    )
    assert ffnn[4].mean == pytest.approx(want, rel=1e-12)
    notes = " ".join(t2.notes)
    assert (
        "3 finished runs not comparable left out: eval.margin=50 where this table has eval.margin=100"
        in notes
    )

    assert "3 finished runs not comparable left out: no settings recorded" in notes
    rnn = rows["Shallow RNN"]
    assert rnn[3] == 1  # seed 1's i_q run was scored on other steps: that seed has no complete cell
    assert (
        "1 finished run(s) scored on another number of test steps left out (1900 where this table has 2000)"
        in notes
    )
    assert "eval.margin, eval.step, eval.max_experiments" not in t2.caption  # the rule reads as prose
    assert "equal eval settings (margin, step, max_experiments, and the signal-complexity" in t2.caption
    assert "Precision (device/autocast dtype): cpu/fp32." in t2.caption


def test_table3_does_not_merge_a_cuda_bf16_run_with_cpu_runs(store):
    cpu, gpu = settings(), settings(precision="cuda/bf16")
    for loss in ("mse", "tv_mse"):
        for t in TARGETS:
            store.run(DIAG, 100, t, 0, loss=loss, sweep="loss", tags=cpu)
    for t in TARGETS:  # seed 1 of tv_mse ran on a GPU in bf16
        store.run(
            DIAG,
            100,
            t,
            1,
            loss="tv_mse",
            sweep="loss",
            tags={**gpu, "motorsweep.device": "cuda", "motorsweep.precision": "bf16"},
        )
    t3 = table3(load_runs(store.uri).records)
    for row in t3.rows:
        assert row[1] == 1 and row[5] == 1  # one seed each side: the bf16 seed is not averaged in
    target = "i_d"
    assert t3.rows[0][6].mean == known(DIAG, 100, target, 0, "tv_mse")[f"test/{target}/mae"]
    assert (
        "3 finished runs not comparable left out: precision=cuda/bf16 where this table has "
        "precision=cpu/fp32" in " ".join(t3.notes)
    )
    assert t3.caption.endswith("Precision (device/autocast dtype): cpu/fp32.")

    # With the GPU runs in the majority the table shows them and leaves the CPU runs out: never both.
    for seed in (2, 3):
        for t in TARGETS:
            for loss in ("mse", "tv_mse"):
                store.run(DIAG, 100, t, seed, loss=loss, sweep="loss", tags=gpu)
    t3 = table3(load_runs(store.uri).records)
    assert [row[1] for row in t3.rows] == [2, 2, 2] and [row[5] for row in t3.rows] == [3, 3, 3]
    assert "precision=cpu/fp32 where this table has precision=cuda/bf16" in " ".join(t3.notes)
    assert "cuda/bf16." in t3.caption and "cpu/fp32" not in t3.caption


def _sensor(
    store: Store,
    target: str,
    seed: int,
    mode: str,
    source: str,
    mae: float,
    window: int = 100,
    tags: dict | None = None,
) -> str:
    tags = tags or (settings("dataset=sensor", mode=mode))
    return store.run(
        DIAG,
        window,
        target,
        seed,
        dataset="sensor",
        sweep="finetune",
        mode=mode,
        init_from=source,
        tags=tags,
        metrics=with_steps(
            {f"test/{target}/mae": mae, f"test/{target}/smape": mae / 2, f"test/{target}/r2": 0.5}
        ),
    )


def test_table4_pairs_the_two_sides_by_their_source_run(store):
    old, new = "a" * 32, "b" * 32  # two simulation-trained source runs (the source was retrained)
    _sensor(store, "i_d", 0, "evaluate", old, 10.0)
    _sensor(store, "i_d", 0, "train", new, 8.0)  # fine-tuned from the retrained source: no pair yet
    for t in ("i_q", "torque"):
        _sensor(store, t, 0, "evaluate", old, 11.0)
        _sensor(store, t, 0, "train", old, 9.0)
    _sensor(store, "i_q", 0, "train", old, 1.0, window=50)  # another window: not Table 4's
    t4 = table4(load_runs(store.uri).records)
    rows = {row[0].split()[0]: row for row in t4.rows}
    assert rows["i_d"][1] is None and rows["i_d"][5] is None  # neither side alone
    assert rows["i_q"][2].mean == 11.0 and rows["i_q"][6].mean == 9.0
    assert (
        "2 finished run(s) without a counterpart from the same source run (init_from) left out"
        in " ".join(t4.notes)
    )

    _sensor(store, "i_d", 0, "evaluate", new, 12.0)  # the retrained source scored as it is: now a pair
    t4 = table4(load_runs(store.uri).records)
    rows = {row[0].split()[0]: row for row in t4.rows}
    assert rows["i_d"][2].mean == 12.0 and rows["i_d"][6].mean == 8.0
    assert "1 run(s) of older source runs or pairs left out" in " ".join(t4.notes)


def test_table4_sides_must_be_scored_alike(store):
    source = "c" * 32
    for t in TARGETS:
        _sensor(store, t, 0, "evaluate", source, 10.0)
        _sensor(store, t, 0, "train", source, 8.0)
    # a fine-tune run scored on fewer experiments is not set against a full evaluation
    _sensor(store, "i_d", 1, "evaluate", "d" * 32, 10.0)
    _sensor(
        store,
        "i_d",
        1,
        "train",
        "d" * 32,
        8.0,
        tags=settings("dataset=sensor", "eval.max_experiments=1", mode="train"),
    )
    t4 = table4(load_runs(store.uri).records)
    assert [row[1] for row in t4.rows] == [1, 1, 1] and [row[5] for row in t4.rows] == [1, 1, 1]
    notes = " ".join(t4.notes)
    assert "eval.max_experiments=1 where this table has eval.max_experiments=None" in notes


def test_table3_marks_rows_from_multi_output_runs(store):
    tags = settings()
    for loss in ("mse", "tv_mse"):  # one multi-output run per loss, no single-output ones
        store.run(DIAG, 100, "all", 0, loss=loss, sweep="loss", tags=tags)
    t3 = table3(load_runs(store.uri).records)
    assert [row[0] for row in t3.rows] == ["i_d (A) †", "i_q (A) †", "torque (N·m) †"]
    assert "† from multi-output runs (target=all)" in " ".join(t3.notes)


def test_a_column_with_no_result_yet_is_right_aligned_like_its_numbers(store):
    store.run(DIAG, 100, "i_d", 0, loss="tv_mse", sweep="loss", tags=settings())  # no MSE-loss run
    lines = to_markdown(table3(load_runs(store.uri).records)).splitlines()
    header = next(ln for ln in lines if ln.startswith("| Quantity"))
    rule = lines[lines.index(header) + 1].strip("|").split("|")
    assert rule[0] == ":---" and set(rule[1:]) == {"---:"}, (header, rule)


def test_the_settings_name_a_model_or_loss_variant_and_not_the_defaults():
    default = config.run_settings(compose_run([]), "cpu/fp32")
    assert not [k for k in default if k.startswith(("model", "loss"))]
    raw = config.run_settings(compose_run(["loss.floor=0", "loss.normalise=false"]), "cpu/fp32")
    assert raw["loss.floor"] == 0 and raw["loss.normalise"] is False
    per_direction = config.run_settings(compose_run(["model.diag_shared=false"]), "cpu/fp32")
    assert per_direction["model.diag_shared"] is False
    # an option added later: at its default not in a run's identity (earlier runs keep theirs), when set
    # a variant and another identity
    tv = compose_run(["loss=tv_mse"])
    assert tv["loss"]["per_target"] is False
    earlier = {**tv, "loss": {k: v for k, v in tv["loss"].items() if k != "per_target"}}
    assert config.config_hash(tv) == config.config_hash(earlier)
    apart = compose_run(["loss=tv_mse", "loss.per_target=true"])
    assert config.config_hash(apart) != config.config_hash(tv)
    assert config.run_settings(apart, "cpu/fp32")["loss.per_target"] is True
    from motorsweep.losses import make_loss

    assert make_loss(apart["loss"]).keywords["per_target"] is True
    # another model or loss by name is a table axis, not a setting
    assert config.run_settings(compose_run(["model=cnn_deep", "loss=mse"]), "cpu/fp32") == default
    assert config.run_settings(compose_run([]), "cpu/fp32", "cpu-0123456789ab")["dataset.folder"] == (
        "cpu-0123456789ab"
    )


def test_table3_and_c3_leave_out_the_raw_tv_formula_runs(store):
    from motorsweep.report import claims

    for seed in (0, 1, 2):
        for loss in ("mse", "tv_mse"):
            store.run(DIAG, 100, "all", seed, loss=loss, sweep="claims", tags=settings())
    for seed in (0, 1):  # later: the paper's raw formula, far worse, under the same loss name
        worse = {k: v + 100 for k, v in known(DIAG, 100, "i_d", seed).items()}
        metrics = {k.replace("/i_d/", f"/{t}/"): v for t in TARGETS for k, v in worse.items()}
        store.run(DIAG, 100, "all", seed, loss="tv_mse", sweep="claims", metrics=metrics,
                  tags=settings("loss.floor=0", "loss.normalise=false"))  # fmt: skip
    records = load_runs(store.uri).records
    t3 = table3(records)
    tv_mae = [row[6].mean for row in t3.rows]
    want = [np.mean([known(DIAG, 100, t, s)[f"test/{t}/mae"] for s in (0, 1, 2)]) for t in TARGETS]
    assert tv_mae == pytest.approx(want, rel=1e-12) and [row[5] for row in t3.rows] == [3, 3, 3]
    assert "2 finished runs not comparable left out: loss.floor=0, loss.normalise=False" in " ".join(t3.notes)
    notes = claims.claims_table([])
    c3 = [r for r in claims.claims(records, notes=notes) if r.claim == "C3" and r.metric == "mae"][0]
    assert c3.n_seeds == 3 and c3.mean_a == pytest.approx(np.mean(want), rel=1e-12)
    assert any("loss.floor=0" in n for n in notes.notes)


def test_table3_and_c3_compare_a_tv_variant_with_mse(store):
    # an experiment of TV-weighted runs normalised per target against plain MSE: the variant is the TV
    # side's own setting, so the two sides pair up (named in a note); one default TV run among them is
    # the TV side's minority and left out
    from motorsweep.report import claims

    for seed in (0, 1, 2):
        store.run(DIAG, 100, "all", seed, loss="mse", sweep="claims", tags=settings("loss=mse"))
        store.run(DIAG, 100, "all", seed, loss="tv_mse", sweep="claims",
                  tags=settings("loss=tv_mse", "loss.per_target=true"))  # fmt: skip
    store.run(DIAG, 100, "all", 0, loss="tv_mse", sweep="claims", tags=settings("loss=tv_mse"))
    records = load_runs(store.uri).records
    t3 = table3(records)
    assert [row[1] for row in t3.rows] == [3, 3, 3] and [row[5] for row in t3.rows] == [3, 3, 3]
    notes = " ".join(t3.notes)
    assert "The TV-weighted MSE runs were trained with loss.per_target=True." in notes
    assert "tv_mse: 1 finished run not comparable left out" in notes and "unrecorded" not in t3.caption
    cnotes = claims.claims_table([])
    c3 = [r for r in claims.claims(records, notes=cnotes) if r.claim == "C3" and r.metric == "mae"][0]
    assert c3.n_seeds == 3
    assert any("trained with loss.per_target=True" in n for n in cnotes.notes), cnotes.notes


def test_c3_leaves_out_runs_scored_with_another_signal_complexity_window(store):
    # the top-quartile-SC SMAPE reads eval.sc_window/sc_stride: a run scored with other ones is not
    # comparable there; at their defaults they are no setting, so existing runs keep their settings
    from motorsweep.report import claims

    assert not [k for k in config.run_settings(compose_run([]), "cpu/fp32") if k.startswith("eval.sc")]
    assert config.run_settings(compose_run(["eval.sc_window=50", "eval.sc_stride=1"]), "cpu/fp32")[
        "eval.sc_window"] == 50  # fmt: skip
    for seed in (0, 1, 2):
        for loss in ("mse", "tv_mse"):
            store.run(DIAG, 100, "all", seed, loss=loss, sweep="claims", tags=settings())
    for seed in (0, 1):  # later: the TV side rescored on shorter SC windows, under the same names
        store.run(DIAG, 100, "all", seed, loss="tv_mse", sweep="claims",
                  tags=settings("eval.sc_window=50", "eval.sc_stride=1"))  # fmt: skip
    notes = claims.claims_table([])
    rows = claims.claims(load_runs(store.uri).records, notes=notes)
    c3 = [r for r in rows if r.claim == "C3" and r.metric == "mae"][0]
    want = np.mean([known(DIAG, 100, t, s)[f"test/{t}/mae"] for t in TARGETS for s in (0, 1, 2)])
    assert c3.n_seeds == 3 and c3.mean_a == pytest.approx(want, rel=1e-12)  # the default-scored runs
    assert any("eval.sc_window=50" in n for n in notes.notes), notes.notes


def test_runs_on_another_folder_of_a_dataset_name_are_left_out(store):
    # two `dataset=cpu` of other sizes: one name, two folders; older runs say it by their path tag only
    for seed in (0, 1, 2):
        tags = {"motorsweep.settings": json.dumps(config.run_settings(compose_run([]), "cpu/fp32",
                                                                      "cpu-aaaaaaaaaaaa"))}  # fmt: skip
        if seed == 0:
            tags = {**settings(), "motorsweep.dataset_path": "/home/me/data/cpu-aaaaaaaaaaaa"}
        for t in TARGETS:
            store.run("ffnn_shallow", 20, t, seed, tags=tags)
    for t in TARGETS:
        other = {**settings(), "motorsweep.dataset_path": "data/cpu-bbbbbbbbbbbb"}
        store.run("ffnn_shallow", 20, t, 3, tags=other)
    t2 = table2(load_runs(store.uri).records)
    assert {row[0]: row for row in t2.rows}["Shallow Feed-Forward"][3] == 3
    assert (
        "3 finished runs not comparable left out: dataset.folder=cpu-bbbbbbbbbbbb where this table has "
        "dataset.folder=cpu-aaaaaaaaaaaa" in " ".join(t2.notes)
    )


def test_c4_pairs_what_table4_pairs(store):
    from motorsweep.report import claims

    for seed in (0, 1, 2):  # the fine-tune arms at W = 100: simulation-trained 10, fine-tuned 5
        source = f"{seed:032d}"
        for t in TARGETS:
            _sensor(store, t, seed, "evaluate", source, 10.0)
            _sensor(store, t, seed, "train", source, 5.0 + 0.1 * seed)
    for seed in (0, 1, 2):  # later: other sources scored as they are at W = 50, no fine-tune yet
        for t in TARGETS:
            _sensor(store, t, seed, "evaluate", f"{seed + 50:032d}", 4.0, window=50)
    # and a fine-tune of seed 0 at another learning rate (from the same source)
    lr = settings("dataset=sensor", "trainer.lr=0.05", mode="train")
    for t in TARGETS:
        _sensor(store, t, 0, "train", f"{0:032d}", 1.0, tags=lr)
    records = load_runs(store.uri).records
    t4 = table4(records)
    assert [row[2].mean for row in t4.rows] == [10.0] * 3
    assert [row[6].mean for row in t4.rows] == [pytest.approx(5.1)] * 3
    c4 = [r for r in claims.claims(records) if r.claim == "C4" and r.metric == "mae"][0]
    assert (c4.n_seeds, c4.mean_a, c4.mean_b) == (3, pytest.approx(5.1), pytest.approx(10.0))
    assert c4.verdict == "holds"  # -5.0, -4.9, -4.8 at the three seeds


def test_the_claims_use_the_dataset_the_report_is_asked_for(store, tmp_path):
    import csv

    from motorsweep.report import build_report

    for dataset, seeds in (("cpu", (0, 1, 2)), ("tiny", (0, 1))):
        for seed in seeds:
            for loss in ("mse", "tv_mse"):
                store.run(DIAG, 100, "all", seed, loss=loss, dataset=dataset, sweep="claims", tags=settings())
    report = build_report(load_runs(store.uri), tmp_path / "rep", dataset="tiny")
    c3 = [r for r in report.claims if r.claim == "C3" and r.metric != "smape_top_sc"]  # no SC scores here
    assert len(c3) == 3 and all(r.n_seeds == 2 for r in c3)
    with open(tmp_path / "rep" / "claims.csv") as f:
        rows = [row for row in csv.DictReader(f) if row["claim"] == "C3" and row["metric"] == "mae"]
    assert [row["n_seeds"] for row in rows] == ["2"]
