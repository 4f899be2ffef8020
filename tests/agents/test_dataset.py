"""Minari datasets from evaluation episodes: what is stored, where, and that the stored sensor
streams replay into the estimators with the live run's estimates."""

import gymnasium as gym
import numpy as np
import pytest

import impenv  # noqa: F401
from agents import dataset as D
from agents.evaluate import evaluate, main
from impenv.contracts import HandleTruth, ProbeTruth, SensorBatch, observation_layout
from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.perception import ImpedancePerception
from impenv.wrappers.human_intention import HumanIntention
from impenv.wrappers.surface_perception import SurfacePerception

minari = pytest.importorskip("minari")

HANDLE = "impenv/AdmittanceHandle-v0"
STRIDE = 10


@pytest.fixture(autouse=True)
def datasets_path(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture(scope="module")
def handle_run(tmp_path_factory):
    """An intention run recorded through the CLI: (dataset path root, live evaluation)."""
    root = tmp_path_factory.mktemp("minari_handle")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root))
    try:
        args = ["--policy", "intention", "--episodes", "2", "--seed", "3", "--max-steps", "25"]
        wrapper = f'{{"stride": {STRIDE}}}'
        assert main([*args, "--wrapper-kwargs", wrapper, "--dataset", "impenv/h-v0"]) == 0
        data = minari.load_dataset("impenv/h-v0")
        live = evaluate(HANDLE, "intention", 1, None, 3, 25, None, {"stride": STRIDE})
        yield root, data, live
    finally:
        mp.undo()


def test_cli_dataset_is_stored_where_minari_keeps_datasets(handle_run):
    root, data, _ = handle_run
    assert (root / "impenv" / "h-v0" / "data").is_dir()
    assert data.total_episodes == 2 and data.total_steps == 50
    ep = next(data.iterate_episodes())
    assert ep.observations.shape == (26, 14) and ep.actions.shape == (25, 2)
    assert ep.rewards.shape == (25,) and not ep.terminations.any()
    assert ep.truncations[-1] and not ep.truncations[:-1].any()  # cut by --max-steps
    assert [m["seed"] for m in data.storage.get_episode_metadata([0, 1])] == [3, 4]


def test_stored_episode_equals_the_live_run(handle_run):
    _, data, live = handle_run
    ep, first = next(data.iterate_episodes()), live.first
    np.testing.assert_array_equal(ep.observations, np.asarray(first.obs))
    np.testing.assert_array_equal(ep.actions, np.asarray(first.actions, dtype=np.float32))
    np.testing.assert_array_equal(ep.rewards, first.rewards)
    # per-step ground truth in the infos
    np.testing.assert_array_equal(ep.infos["x_d"], [i["x_d"] for i in first.infos])
    np.testing.assert_array_equal(
        ep.infos["human_stiffness"], [i["human_stiffness"] for i in first.infos]
    )
    np.testing.assert_array_equal(
        ep.infos["reward_terms/effort"], [i["reward_terms"]["effort"] for i in first.infos]
    )
    # raw sensor batches and truth, bit-identical, reset batch (one sample) included
    batches = D.sensor_batches(ep)
    assert len(batches) == 26 and len(batches[0]) == 1 and len(batches[1]) == 10
    assert all(b == SensorBatch.of(i) for b, i in zip(batches, first.infos, strict=True))
    truths = D.truths(ep)
    assert all(isinstance(t, HandleTruth) for t in truths)
    assert all(t == HandleTruth.of(i) for t, i in zip(truths, first.infos, strict=True))


def _intention_features(batches, stride):
    """What HumanIntention computes from the sensor stream: the features of every step."""
    est = IntentionEstimator(model="impedance")
    count, rows = 0, []
    for b in batches:
        x, v, a, u, t = b.position, b.velocity, b.acceleration, b.force, b.t
        for k in range((-count) % stride, len(t), stride):
            est.update(x[k], v[k], a[k], u[k], t=t[k])
        count += len(t)
        tt = t[-1:]
        dm, dv = est.predict_desired(x[-1:], v[-1:], t=tt)
        fm, fv = est.predict_force(x[-1:], v[-1:], a[-1:], t=tt)
        rows.append(np.concatenate([dm[0] - x[-1], np.sqrt(dv[0]), fm[0], np.sqrt(fv[0])]))
    return np.array(rows)


def test_replay_into_intention_estimator_gives_the_live_estimates(handle_run):
    _, data, _ = handle_run
    ep = next(data.iterate_episodes())
    layout = observation_layout(HumanIntention(gym.make(HANDLE)))
    live = np.concatenate(
        [ep.observations[:, layout.slice(n)] for n in ("intention_error", "intention_std")]
        + [ep.observations[:, layout.slice(n)] for n in ("force_prediction",)]
        + [ep.observations[:, layout.slice("force_prediction_std")]],
        axis=1,
    )
    replay = _intention_features(D.sensor_batches(ep), STRIDE)
    np.testing.assert_allclose(replay.astype(np.float32), live, rtol=1e-6, atol=1e-9)
    # the replay is sensitive to the stream: dropping the reset sample changes the estimates
    shifted = _intention_features(D.sensor_batches(ep)[1:], STRIDE)
    assert not np.allclose(shifted[-1].astype(np.float32), live[-1], rtol=1e-6, atol=1e-9)


def test_surface_dataset_replays_into_impedance_perception(datasets_path):
    kwargs = {"surface": "sponge", "angle": 10.0}
    data = D.record_dataset(
        "probe-v0", "impenv/SurfaceForce-v0", "surface_force", 1, kwargs, seed=1, max_steps=120
    )
    assert (datasets_path / "probe-v0" / "data").is_dir()
    ep = next(data.iterate_episodes())
    assert ep.infos["material"][0] == "sponge"
    assert ep.infos["in_contact"].dtype == bool and ep.infos["in_contact"].any()
    a = np.radians(10.0)
    np.testing.assert_allclose(ep.infos["surface_normal"][0], [-np.sin(a), np.cos(a)], atol=1e-12)
    assert all(isinstance(t, ProbeTruth) for t in D.truths(ep))
    batches = D.sensor_batches(ep)
    assert batches[0].force_raw is not None and len(batches[0]) == 1 and len(batches[1]) == 5
    env = SurfacePerception(gym.make("impenv/SurfaceForce-v0", **kwargs))
    layout = observation_layout(env)
    per = ImpedancePerception(2, float(env.unwrapped.config["sensor_dt"]))
    valid, normal, kappa, mu = [], [], [], []
    for b in batches:
        for p, f in zip(b.position, b.force, strict=True):
            per.update(p, f)
        s = per.surface()
        valid.append(s.valid)
        normal.append(s.normal if s.valid else np.zeros(2))
        kappa.append(s.stiffness if s.valid else 0.0)
        mu.append(s.friction if s.valid else 0.0)
    obs = ep.observations
    valid = np.array(valid)
    assert valid.sum() > 10
    np.testing.assert_array_equal(valid, obs[:, layout.slice("estimate_valid")][:, 0] > 0.5)
    np.testing.assert_allclose(
        np.array(normal, np.float32), obs[:, layout.slice("surface_normal")], atol=1e-7
    )
    np.testing.assert_allclose(
        np.array(kappa, np.float32), obs[:, layout.slice("surface_stiffness")][:, 0], rtol=1e-6
    )
    np.testing.assert_allclose(
        np.array(mu, np.float32),
        obs[:, layout.slice("surface_friction")][:, 0],
        rtol=1e-6,
        atol=1e-7,
    )


def test_dataset_ids_are_checked_before_any_work(datasets_path, monkeypatch, capsys):
    monkeypatch.setattr(
        "agents.evaluate.evaluate", lambda *a, **k: pytest.fail("evaluation ran first")
    )
    for bad, message in (("handle", "name-vN"), ("a b-v0", "not a Minari dataset id")):
        assert main(["--dataset", bad]) == 2
        assert message in capsys.readouterr().err
    (datasets_path / "taken-v0").mkdir(parents=True)
    assert main(["--dataset", "taken-v0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already exists" in err[0] and "delete" in err[0]


def test_padding_and_inconsistent_keys():
    rows = [np.ones((1, 2)), 2 * np.ones((3, 2))]
    padded = D._pad(rows, 4)
    assert padded.shape == (2, 4, 2)
    assert np.isnan(padded[0, 1:]).all() and (padded[1, :3] == 2).all()
    recs = [
        D.info_record({"a": 1.0, "ev": [], "s": "x"}),
        D.info_record({"a": 2.0, "ev": [(0.1, "c")], "s": "y"}),
    ]
    assert D._common(recs) == ["a", "s"]  # the event list changes length: left out
