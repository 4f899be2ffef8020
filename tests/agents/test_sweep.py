"""impenv-sweep: statistics against hand-computed and exact-bootstrap values, config validation
before Ray starts, one trial's artefacts in-process, and a 2-trial sweep on a local Ray."""

import csv
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from agents import stats, sweep
from agents.evaluate import evaluate

ENV = "impenv/AdmittanceHandle-v0"


# --------------------------------------------------------------------------------------------
# Statistics


def exact_bootstrap_means(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every resample (with replacement) of ``x``: its mean and its probability."""
    n = len(x)
    means = np.array([np.mean(x[list(idx)]) for idx in itertools.product(range(n), repeat=n)])
    return means, np.full(means.size, float(n) ** -n)


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values, kind="stable")
    cdf = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cdf, q - 1e-12)])


def test_iqm_and_mean_hand_computed():
    scores = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]
    iqm, mean = stats.interval_estimates(scores, reps=200)
    assert iqm.value == pytest.approx((3 + 4 + 5 + 6) / 4)  # middle 50 %: 2 cut per side
    assert mean.value == pytest.approx(128 / 8)
    iqm3, mean3 = stats.interval_estimates([1.0, 2.0, 30.0], reps=200)
    assert iqm3.value == pytest.approx(mean3.value) == pytest.approx(11.0)  # 3 runs: no cut


def test_two_runs_percentile_interval_is_their_range():
    # resampling 2 runs: means a, (a+b)/2, b with probabilities 1/4, 1/2, 1/4 -> 95 % = [a, b]
    _, mean = stats.interval_estimates([0.3, 0.7], reps=2000)
    assert (mean.low, mean.high) == pytest.approx((0.3, 0.7))


def test_bootstrap_interval_matches_exact_bootstrap_distribution():
    x = np.array([0.0, 1.1, 2.9, 7.3, 4.2])
    means, weights = exact_bootstrap_means(x)
    _, mean = stats.interval_estimates(x, reps=5000, seed=3)
    # Monte-Carlo percentiles of 5000 resamples: their level is within ±0.01 of 2.5 / 97.5 %
    assert weighted_quantile(means, weights, 0.015) <= mean.low
    assert mean.low <= weighted_quantile(means, weights, 0.035)
    assert weighted_quantile(means, weights, 0.965) <= mean.high
    assert mean.high <= weighted_quantile(means, weights, 0.985)
    _, narrow = stats.interval_estimates(x, reps=5000, seed=3, confidence=0.5)
    assert mean.low < narrow.low < narrow.high < mean.high


def test_bootstrap_is_stratified_by_task():
    # two constant tasks: resampling within each task gives exactly their mean; a bootstrap
    # that pooled the runs of both tasks would give a wide interval
    scores = np.column_stack([np.zeros(6), np.full(6, 10.0)])
    iqm, mean = stats.interval_estimates(scores, reps=500)
    assert (mean.value, mean.low, mean.high) == pytest.approx((5.0, 5.0, 5.0))
    assert iqm.value == pytest.approx(5.0)


def test_intervals_reproducible_and_global_rng_untouched():
    # rliable resamples with NumPy's legacy global generator: interval_estimates must pin it
    x = np.random.default_rng(0).normal(size=5)
    saved = np.random.get_state()  # noqa: NPY002
    try:
        np.random.seed(123)  # noqa: NPY002
        before = np.random.get_state()[1].copy()  # noqa: NPY002
        a = stats.interval_estimates(x, reps=300, seed=7)
        assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002
        np.random.seed(999)  # noqa: NPY002  (another global state: same result)
        assert stats.interval_estimates(x, reps=300, seed=7) == a
        assert stats.interval_estimates(x, reps=300, seed=8) != a
    finally:
        np.random.set_state(saved)  # noqa: NPY002


def test_student_t_interval_hand_computed():
    t = stats.student_t_interval([1.0, 2.0, 3.0])
    half = 4.302652729911275 / np.sqrt(3.0)  # t_{2, 0.975} (tables), s = 1
    assert (t.value, t.low, t.high) == pytest.approx((2.0, 2.0 - half, 2.0 + half))
    assert stats.student_t_interval([4.0]).low is None


def test_coverage_t_holds_and_percentile_bootstrap_undercovers_with_three_seeds():
    rng = np.random.default_rng(11)
    samples = rng.normal(2.0, 0.5, size=(2000, 3))
    hits_t = [(iv.low <= 2.0 <= iv.high) for iv in (stats.student_t_interval(s) for s in samples)]
    assert 0.93 <= np.mean(hits_t) <= 0.97
    hits_boot = []
    for i, s in enumerate(samples[:100]):
        _, mean = stats.interval_estimates(s, reps=200, seed=i)
        hits_boot.append(mean.low <= 2.0 <= mean.high)
    assert np.mean(hits_boot) < 0.88  # the pitfall: nominal 95 %, about 3/4 with n = 3


def test_aggregate_drops_nonfinite_runs_and_handles_one_run():
    agg = stats.aggregate([0.2, np.nan, 0.4, 0.6], reps=300)
    assert (agg.n, agg.n_nonfinite) == (3, 1)
    assert agg.mean.value == pytest.approx(0.4) and agg.std == pytest.approx(0.2)
    assert agg.mean.low is not None and agg.mean_t.low < agg.mean.low
    one = stats.aggregate([0.5, np.inf])
    assert (one.n, one.mean.value, one.mean.low, one.iqm.high, one.std) == (
        1,
        0.5,
        None,
        None,
        None,
    )
    with pytest.raises(ValueError, match="no finite runs"):
        stats.aggregate([np.nan])
    with pytest.raises(ValueError, match="confidence"):
        stats.aggregate([1.0, 2.0], confidence=1.0)
    with pytest.raises(ValueError, match="shape"):
        stats.aggregate(np.zeros((2, 2, 2)))


# --------------------------------------------------------------------------------------------
# Configuration


def base_config(**overrides) -> dict:
    cfg = {
        "name": "t",
        "env": ENV,
        "env_kwargs": {"imp": {"human": "impedance"}},
        "seeds": [0, 1],
        "scripted": ["passive"],
        "evaluation": {"episodes": 1, "max_steps": 30},
        "statistics": {"reps": 200},
    }
    cfg.update(overrides)
    return cfg


def test_parse_config_grid_and_names():
    cfg = sweep.parse_config(
        base_config(
            seeds=3,
            scripted=["passive", {"policy": "intention", "label": "int2"}],
            train={"algos": ["ppo", "sac"], "wrappers": ["none", "intention"]},
        )
    )
    keys = [p.key for p in cfg.policies]
    assert keys == ["passive", "int2", "ppo-none", "ppo-intention", "sac-none", "sac-intention"]
    trials = cfg.trials()
    assert len(trials) == 6 * 1 * 3 and cfg.seeds == (0, 1, 2)
    assert trials[-1].relpath == Path("trials/sac-intention/imp/seed_2")
    reduced = sweep.restrict(cfg, ["ppo-none"], ["imp"], timesteps=64)
    assert [p.key for p in reduced.policies] == ["ppo-none"] and reduced.train.timesteps == 64
    assert cfg.train.time_budget is None and reduced.train.time_budget is None
    assert sweep.restrict(cfg, time_budget=90).train.time_budget == 90.0
    other = sweep.restrict(cfg, seeds=[2, 5])
    assert other.seeds == (2, 5) and other.trials()[0].relpath.name == "seed_2"
    timed = sweep.parse_config(base_config(train={"algos": ["ppo"], "time_budget": 1800}))
    assert timed.train.time_budget == 1800.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"trian": {}}, r"unknown key\(s\) \['trian'\] in the top level"),
        ({"env": 3}, "env must be a Gymnasium id"),
        ({"seeds": 0}, "seeds must be an integer >= 1"),
        ({"seeds": [0, 0]}, "seeds must be distinct"),
        ({"seeds": [0, -1]}, r"seeds\[1\] must be an integer >= 0"),
        ({"seeds": "three"}, "seeds must be a count"),
        ({"env_kwargs": {"a b": {}}}, "env_kwargs key must be a name"),
        ({"env_kwargs": {"imp": [1]}}, "env_kwargs.imp must be a mapping"),
        ({"scripted": ["teleport"]}, r"scripted\[0\].policy must be one of"),
        ({"scripted": [{"policy": "passive", "gain": 1}]}, r"unknown key\(s\) \['gain'\]"),
        ({"scripted": ["passive", "passive"]}, "occur twice"),
        ({"scripted": [], "train": None}, "no policy"),
        ({"train": {"algos": ["dqn"]}}, "train.algos must be a non-empty list"),
        ({"train": {"algos": ["ppo"], "timesteps": 0}}, "train.timesteps must be an integer"),
        ({"train": {"algos": ["ppo"], "timesteps": True}}, "train.timesteps must be an integer"),
        ({"train": {"algos": ["ppo"], "wrappers": ["x"]}}, r"train.wrappers\[0\]"),
        *(
            ({"train": {"algos": ["ppo"], "time_budget": v}}, "train.time_budget must be a finite")
            for v in (0, -1.0, float("inf"), "long", True)
        ),
        ({"train": {"algos": ["ppo"], "hyperparams": {"sac": {}}}}, "not in train.algos"),
        ({"train": {"algos": ["ppo"], "wrapper_kwargs": {"intention": {}}}}, "used by no"),
        ({"train": {"algos": ["ppo"], "normalize": "yes"}}, "train.normalize"),
        ({"train": {"algos": ["ppo"], "vector": "gpu"}}, "train.vector must be"),
        ({"train": {"algos": ["ppo"], "lr": 1}}, r"unknown key\(s\) \['lr'\] in train"),
        ({"evaluation": {"episodes": 0}}, "evaluation.episodes must be"),
        ({"evaluation": {"max_steps": 0}}, "evaluation.max_steps must be an integer >= 1 or null"),
        ({"statistics": {"confidence": 1.5}}, "statistics.confidence"),
        ({"statistics": {"reps": 10}}, "statistics.reps must be an integer >= 100"),
        ({"statistics": {"metrics": []}}, "statistics.metrics must be a non-empty list"),
    ],
)
def test_parse_config_rejects(overrides, message):
    with pytest.raises(sweep.SweepError, match=message):
        sweep.parse_config(base_config(**overrides))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"env": "impenv/Nope-v0"}, "env: "),
        ({"env_kwargs": {"bad": {"human": "robot"}}}, "env_kwargs.bad: "),
        ({"statistics": {"metrics": ["normal_force_rms_error"]}}, "not measured on"),
        ({"scripted": [{"policy": "intention", "policy_kwargs": {"zz": 1}}]}, "policy intention"),
        (
            {"train": {"algos": ["ppo"], "hyperparams": {"ppo": {"n_stepz": 8}}}},
            "policy ppo-none on env_kwargs.imp: .*n_stepz",
        ),
        (
            {"train": {"algos": ["ppo"], "hyperparams": {"ppo": {"learning_rate": "fast"}}}},
            "policy ppo-none on env_kwargs.imp: .*learning_rate",
        ),
    ],
)
def test_check_buildable_rejects(tmp_path, overrides, message):
    with pytest.raises(sweep.SweepError, match=message):
        sweep.check_buildable(sweep.parse_config(base_config(**overrides)), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


@pytest.mark.parametrize(
    ("content", "extra", "message"),
    [
        (base_config(extra=1), [], "unknown key"),
        ("env: [unclosed\n", [], "is not valid YAML at line"),
        (None, [], "cannot read"),
        (base_config(), ["--policies", "ppo"], r"--policies \['ppo'\] not in the sweep"),
        (base_config(), ["--envs", "nope"], r"--envs \['nope'\]"),
        (base_config(), ["--max-concurrent", "0"], "--max-concurrent must be >= 1"),
        (base_config(), ["--timesteps", "0"], "--timesteps must be >= 1"),
        (base_config(), ["--time-budget", "0"], "--time-budget must be a finite number"),
        (base_config(), ["--seeds", "1", "1"], "--seeds must be distinct"),
        (base_config(), ["--seeds", "-1"], r"--seeds\[0\] must be an integer >= 0"),
        (base_config(), ["--time-budget", "nan"], "--time-budget must be a finite number"),
        (base_config(), ["--out", "FILE/sub"], "--out .*cannot create"),
        (base_config(), ["--address", "127.0.0.1:1"], "--address 127.0.0.1:1: cannot connect"),
        (base_config(), ["--address", "nohost"], "expected host:port"),
    ],
)
def test_main_bad_input_exits_2_with_one_line_before_ray(tmp_path, capsys, content, extra, message):
    path = (
        tmp_path / "missing.yaml" if content is None else write_yaml(tmp_path / "s.yaml", content)
    )
    (tmp_path / "FILE").write_text("")
    extra = [str(tmp_path / e) if e.startswith("FILE") else e for e in extra]
    ray_loaded = "ray" in sys.modules
    assert sweep.main([str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("impenv-sweep: error: ") and err.count("\n") == 1
    assert __import__("re").search(message, err), err
    assert ray_loaded or "ray" not in sys.modules  # nothing started Ray


def test_dry_run_lists_trials(tmp_path, capsys):
    path = write_yaml(tmp_path / "s.yaml", base_config(scripted=["passive", "intention"]))
    assert sweep.main([str(path), "--dry-run", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert out.startswith("4 trial(s) of t on") and "trials/intention/imp/seed_1" in out
    assert not (tmp_path / "o").exists()


def test_summarize_tables_from_trial_rows(tmp_path):
    cfg = sweep.parse_config(base_config(seeds=3, scripted=["passive", "intention"]))
    rows = [
        {"policy": "passive", "wrapper": "-", "env": "imp", "seed": s, "human_effort": e,
         "deviation": d}
        for s, e, d in [(0, 1.0, 0.001), (1, 2.0, 0.002), (2, 3.0, 0.006)]
    ] + [
        {"policy": "intention", "wrapper": "-", "env": "imp", "seed": 0, "human_effort": 0.2,
         "deviation": 0.001},
        {"policy": "intention", "wrapper": "-", "env": "imp", "seed": 2,
         "human_effort": float("nan"), "deviation": 0.002},
    ]  # fmt: skip
    summary = sweep.summarize(rows, cfg)
    passive, intention = summary
    e = passive["metrics"]["human_effort"]
    half = 4.302652729911275 / np.sqrt(3.0)
    assert (e["n"], e["iqm"], e["mean"], e["std"]) == (3, 2.0, 2.0, 1.0)
    assert e["mean_t_ci"] == pytest.approx([2.0 - half, 2.0 + half])
    assert e["mean_ci"] == pytest.approx([1.0, 3.0])  # 3 runs: the min/max resamples have 1/27
    assert intention["n_missing"] == 1 and intention["seeds"] == [0, 2]
    ie = intention["metrics"]["human_effort"]
    assert (ie["n"], ie["n_nonfinite"], ie["mean"], ie["mean_ci"]) == (1, 1, 0.2, [None, None])
    table = sweep.markdown_table(summary, cfg).splitlines()
    assert table[2] == (
        f"| passive | - | imp | 3 | 2 [1, 3] | 2 [1, 3] t[{2 - half:.4g}, {2 + half:.4g}] "
        f"| 3 [1, 6] | 3 [1, 6] t[{3 - np.sqrt(7) * half:.4g}, {3 + np.sqrt(7) * half:.4g}] |"
    )  # deviation shown in mm
    assert table[3].startswith("| intention | - | imp | 2 | 0.2 [–] | 0.2 [–] t[–] | 1.5 [1, 2]")
    paths = sweep.write_tables(rows, summary, cfg, tmp_path, {"wall_time_s": 1.0})
    assert [p.name for p in paths] == ["results.csv", "summary.md", "summary.csv", "summary.json"]
    table_csv = list(csv.DictReader(paths[2].open()))
    assert float(table_csv[0]["human_effort_mean_t_high"]) == pytest.approx(2.0 + half)
    assert json.loads(paths[3].read_text())["groups"][1]["n_missing"] == 1


# --------------------------------------------------------------------------------------------
# One trial, in-process: the same artefacts as impenv-train + impenv-eval


def test_execute_trained_trial_matches_train_then_evaluate(tmp_path):
    cfg = sweep.parse_config(
        base_config(
            scripted=[],
            seeds=[1],
            train={
                "algos": ["ppo"],
                "timesteps": 64,
                "hyperparams": {"ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1}},
                "eval_freq": 64,
                "eval_episodes": 1,
                "checkpoint_freq": 64,
                "max_episode_steps": 40,
                "time_budget": 1000,
            },
            evaluation={"episodes": 2, "max_steps": 30, "seed": 500},
        )
    )
    (trial,) = cfg.trials()
    payload = {
        "policy": sweep.asdict(trial.policy),
        "env": {"name": trial.env, "kwargs": trial.env_kwargs},
        "seed": trial.seed,
        "sweep": {
            "env_id": ENV,
            "out": str(tmp_path),
            "train": sweep.asdict(cfg.train),
            "evaluation": sweep.asdict(cfg.evaluation),
        },
    }
    row = sweep.execute_trial(payload)
    folder = tmp_path / "trials/ppo-none/imp/seed_1"
    assert row["trial_dir"] == str(folder)
    for name in ("config.json", "metrics.json", "metrics.csv"):
        assert (folder / name).is_file(), name
    assert (folder / "model").is_dir() and (folder / "best").is_dir()  # impenv-train's layout
    config = json.loads((folder / "config.json").read_text())
    assert (config["seed"], config["timesteps"], config["env_kwargs"]) == (
        1,
        64,
        {"human": "impedance"},
    )
    assert config["time_budget_s"] == 1000.0  # passed through to agents.train
    assert (row["trained_timesteps"], row["stopped_by"]) == (64, "timesteps")
    assert set(row) <= sweep._ROW_KEYS  # every field survives the Ray result filter
    metrics = json.loads((folder / "metrics.json").read_text())
    assert [e["seed"] for e in metrics["episodes"]] == [502, 503]  # 500 + seed * episodes + i
    assert metrics["trial"] == {"policy": "ppo", "wrapper": "none", "env": "imp", "seed": 1}
    assert metrics["policy"] == f"sb3:{folder / 'model'}"
    direct = evaluate(ENV, f"sb3:{folder}", 2, {"human": "impedance"}, seed=502, max_steps=30)
    assert row["human_effort"] == direct.summary["human_effort"]["mean"]
    assert row["deviation"] == metrics["summary"]["deviation"]


# --------------------------------------------------------------------------------------------
# Ray: a 2-trial sweep end to end on a local Ray with 2 CPUs


def _children() -> set[int]:
    import psutil

    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_two_trial_sweep_on_local_ray(tmp_path, capsys):
    ray = pytest.importorskip("ray")
    before = _children()
    path = write_yaml(tmp_path / "two.yaml", base_config(name="two"))
    out = tmp_path / "out"
    start = time.perf_counter()
    rc = sweep.main([str(path), "--out", str(out), "--max-concurrent", "2"])
    wall = time.perf_counter() - start
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert not ray.is_initialized()
    per_seed = []
    for seed in (0, 1):
        folder = out / f"trials/passive/imp/seed_{seed}"
        m = json.loads((folder / "metrics.json").read_text())
        assert m["policy"] == "passive" and m["seed"] == 100_000 + seed
        assert len(m["episodes"]) == 1 and (folder / "metrics.csv").is_file()
        per_seed.append(m["summary"]["human_effort"])
    assert per_seed[0] != per_seed[1]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["policy"], r["seed"]) for r in rows] == [("passive", "0"), ("passive", "1")]
    summary = json.loads((out / "summary.json").read_text())
    (group,) = summary["groups"]
    effort = group["metrics"]["human_effort"]
    assert effort["per_seed"] == per_seed and effort["n"] == 2
    assert effort["mean"] == pytest.approx(np.mean(per_seed))
    assert effort["mean_ci"] == pytest.approx([min(per_seed), max(per_seed)])  # 2 runs: range
    assert summary["failures"] == [] and summary["n_trials"] == 2
    table = (out / "summary.md").read_text()
    assert table.startswith("| policy | wrapper | env | seeds | human effort IQM (N) [95 % CI]")
    assert f"| passive | - | imp | 2 | {np.mean(per_seed):.4g} [" in table
    assert (out / "sweep.json").is_file() and (out / "ray/tune").is_dir()
    assert "[2/2] passive/imp/seed_" in printed
    deadline = time.monotonic() + 20.0
    while (_children() - before) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not (_children() - before), "Ray left processes behind"
    print(f"two-trial sweep wall time {wall:.1f} s")
