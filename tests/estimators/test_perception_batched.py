"""BatchedImpedancePerception and search_surfaces equal the single estimator and search.

Independent truth is the single :class:`ImpedancePerception` (itself tested against closed
forms and synthetic truth) fed the same samples, plus the synthetic surfaces' truth. Float
tolerance: sums and fits to 1e-9 relative; the searched numbers to 1e-6 relative (the damped
Newton polish stops within its convergence tolerance, which rounding can move); flags and
events exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from impenv.estimators.perception import ImpedancePerception, search_surface
from impenv.estimators.perception.batched import BatchedImpedancePerception
from impenv.estimators.perception.batched_surface import search_surfaces
from impenv.estimators.perception.synthetic import sliding_contact

RTOL = 1e-6
NUMBERS = ("stiffness", "stiffness_bound", "friction", "friction_bound", "criterion", "gate")


def _streams(d: int, count: int, seed: int = 0, duration: float = 0.6) -> list:
    rng = np.random.default_rng(seed)
    runs = []
    for i in range(count):
        normal = rng.normal(size=d)
        normal[-1] = abs(normal[-1]) + 1.0
        runs.append(
            sliding_contact(
                normal,
                float(rng.uniform(150.0, 3000.0)),
                float(rng.uniform(0.1, 0.6)),
                seed=seed + i,
                duration=duration,
            )
        )
    return runs


def _close(a, b, rtol=RTOL) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return bool(np.all(np.abs(a - b) <= rtol * np.maximum(1.0, np.abs(a))))


def _compare(singles, batched, envs=None) -> int:
    """Assert every copy's surface estimate equals its single estimator's; count valid ones."""
    est = batched.surface()
    valid = 0
    for i, s in enumerate(singles):
        if envs is not None and i not in envs:
            continue
        e = s.surface()
        assert e.valid == est.valid[i] and e.in_contact == est.in_contact[i], i
        assert _close(e.normal, est.normal[i]) and _close(e.tangent, est.tangent[i]), i
        for name in NUMBERS:
            assert _close(getattr(e, name), getattr(est, name)[i]), (i, name)
        valid += int(e.valid)
    return valid


def _assert_same_internals(s: ImpedancePerception, b: BatchedImpedancePerception, i: int):
    """The residual test's model and the contact state machine's memory of copy ``i``."""
    det, sm = s.detector, s.contacts
    scale = np.max(np.abs(det.p))
    np.testing.assert_allclose(det.p, b._block[i, :, : s.m], rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(det.theta, b._block[i, :, s.m :], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(det.var, b._var[i], rtol=1e-9)
    assert det.cusum == pytest.approx(b._cusum[i], rel=1e-9, abs=1e-9)
    assert (det.samples, det.skipped, sm.state) == (
        b._samples[i],
        b.detector_skipped[i],
        b._state[i],
    )
    assert sm._peak == pytest.approx(b._peak[i], rel=1e-12)
    assert sm._recontact_force == pytest.approx(b._recontact[i], rel=1e-12)
    np.testing.assert_allclose(sm._u, b._u[i], rtol=1e-12, atol=1e-15)
    assert (sm._below, sm._released, sm._pending_until, sm._holdoff_until) == (
        b._below[i],
        b._released[i],
        b._pending_until[i],
        b._holdoff_until[i],
    )


def _feed(singles, batched, positions, forces, lengths, check_every=25) -> int:
    """Feed per-copy streams of different lengths (shorter copies go inactive)."""
    n = max(lengths)
    valid = 0
    N, d = len(singles), positions[0].shape[1]
    for k in range(n):
        act = np.array([k < m for m in lengths])
        p, f = np.zeros((N, d)), np.zeros((N, d))
        for i in np.flatnonzero(act):
            p[i], f[i] = positions[i][k], forces[i][k]
        ev = batched.update(p, f, act)
        for i in np.flatnonzero(act):
            assert singles[i].update(p[i], f[i]) == ev[i]
        if k % check_every == check_every - 1:
            valid += _compare(singles, batched)
    for s, i in zip(singles, range(N), strict=True):
        assert s.n_samples == batched.n_samples[i] and s.n_skipped == batched.n_skipped[i]
        assert [(e.time, e.kind) for e in s.events] == [(e.time, e.kind) for e in batched.events[i]]
        np.testing.assert_allclose(s.sums[0], batched._g[i, : s.m, : s.m], rtol=1e-9, atol=1e-9)
        _assert_same_internals(s, batched, i)
    return valid


@pytest.mark.parametrize("d", [2, 3])
def test_equals_single_estimators_on_synthetic_sliding(d: int) -> None:
    runs = _streams(d, 5, seed=10 * d)
    singles = [ImpedancePerception(d, runs[0].dt, detect=False) for _ in runs]
    batched = BatchedImpedancePerception(len(runs), d, runs[0].dt, detect=False)
    lengths = [len(r.position) - 20 * i for i, r in enumerate(runs)]
    valid = _feed(singles, batched, [r.position for r in runs], [r.force for r in runs], lengths)
    assert valid >= 5 * len(runs)  # the comparison covered valid estimates
    # and those estimates find the synthetic truth (the independent check of both)
    est = batched.surface()
    for i, r in enumerate(runs):
        assert est.valid[i]
        assert abs(float(est.normal[i] @ r.normal)) > np.cos(np.radians(5.0))
        assert abs(est.stiffness[i] - r.stiffness) < 0.2 * r.stiffness


def test_contact_events_skips_and_recentring_match(monkeypatch: pytest.MonkeyPatch) -> None:
    """Touchdown/lift-off streams with the detector on, bad samples injected mid-stream (NaN,
    absurd force, a position jump) and a long slide that recentres p_ref."""
    rng = np.random.default_rng(4)
    positions, forces = [], []
    for i in range(4):
        r = sliding_contact(
            np.array([0.1 * i, 1.0]), 400.0 + 300 * i, 0.3, seed=i, duration=1.2, speed=0.05
        )
        free = 150 + 30 * i  # free-space samples before and after the contact
        p0 = r.position[0] + np.array([0.0, 3e-3])
        pos = np.concatenate([np.repeat(p0[None], free, 0), r.position, r.position[-1:] + 3e-3])
        frc = np.concatenate([np.zeros((free, 2)), r.force, np.zeros((1, 2))])
        pos = np.concatenate([pos, np.repeat(pos[-1:], free, 0)])
        frc = np.concatenate([frc, np.zeros((free, 2))])
        frc = frc + 0.002 * rng.standard_normal(frc.shape)
        k = free + 200 + 10 * i
        pos[k] = np.nan
        frc[k + 40] = [1e6, 0.0]
        pos[k + 120] = pos[k + 120] + 1.0  # a jump farther than max_speed · dt
        pos[k + 160 :] += [0.015, 0.0]  # a 15 mm step (accepted: the forgetting floors hold)
        positions.append(pos)
        forces.append(frc)
    singles = [ImpedancePerception(2, 2e-3) for _ in positions]
    batched = BatchedImpedancePerception(len(positions), 2, 2e-3)
    recentred = []
    original = batched._recentre
    monkeypatch.setattr(
        batched, "_recentre", lambda i, shift: (recentred.append(i), original(i, shift))
    )
    valid = _feed(singles, batched, positions, forces, [len(p) for p in positions], 7)
    assert any(s.contacts._peak > 0.0 and s.contacts.state == -1 for s in singles)
    assert valid > 50
    assert all(len(s.events) >= 2 for s in singles)
    assert all(s.n_skipped == 3 for s in singles)
    assert len(recentred) >= 4  # p_ref moved during the slides


def test_reset_of_some_copies_leaves_the_others() -> None:
    runs = _streams(2, 3, seed=1, duration=0.4)
    batched = BatchedImpedancePerception(3, 2, runs[0].dt, detect=False)
    singles = [ImpedancePerception(2, runs[0].dt, detect=False) for _ in runs]
    half = len(runs[0].position) // 2
    for k in range(half):
        p = np.stack([r.position[k] for r in runs])
        f = np.stack([r.force[k] for r in runs])
        batched.update(p, f)
        for s, pi, fi in zip(singles, p, f, strict=True):
            s.update(pi, fi)
    batched.reset(np.array([1]))
    singles[1].reset()
    for k in range(half, len(runs[0].position)):
        p = np.stack([r.position[k] for r in runs])
        f = np.stack([r.force[k] for r in runs])
        batched.update(p, f)
        for s, pi, fi in zip(singles, p, f, strict=True):
            s.update(pi, fi)
    assert batched.n_samples.tolist() == [s.n_samples for s in singles]
    assert _compare(singles, batched) == 3


def test_padding_must_be_masked() -> None:
    """Pitfall: feeding a vector step's NaN padding as samples (no ``active``) is not the same
    stream: each padded row is skipped and restarts the finger/regressor history."""
    run = _streams(2, 1, seed=2, duration=0.5)[0]
    masked = BatchedImpedancePerception(1, 2, run.dt, detect=False)
    naive = BatchedImpedancePerception(1, 2, run.dt, detect=False)
    single = ImpedancePerception(2, run.dt, detect=False)
    for k in range(len(run.position)):
        p, f = run.position[k][None], run.force[k][None]
        single.update(p[0], f[0])
        masked.update(p, f)
        naive.update(p, f)
        if k % 5 == 4:  # a step of this sub-env ended one sample short of another's
            pad = np.full((1, 2), np.nan)
            masked.update(pad, pad, np.zeros(1, dtype=bool))
            naive.update(pad, pad)
    assert masked.n_skipped[0] == 0 and naive.n_skipped[0] > 0
    s, m, n = single.surface(), masked.surface(), naive.surface()
    assert _close(s.stiffness, m.stiffness[0])
    assert not _close(s.stiffness, n.stiffness[0], rtol=1e-3)


@pytest.mark.parametrize("d", [2, 3])
def test_search_surfaces_equals_search_surface(d: int) -> None:
    rng = np.random.default_rng(d)
    ks, ps, ss = [], [], []
    for _ in range(40):
        n = rng.normal(size=d)
        n /= np.linalg.norm(n)
        t = rng.normal(size=d)
        t -= (t @ n) * n
        t /= np.linalg.norm(t)
        kappa = rng.uniform(50.0, 700.0)
        k = np.outer(kappa * n + kappa * rng.uniform(0, 0.8) * t, n)
        a = rng.normal(size=(d, d))
        p = a @ a.T * 1e-6 + 1e-7 * np.eye(d)
        b = rng.normal(size=(d, d))
        s = b @ b.T * 1e-3 + 1e-4 * np.eye(d)
        ks.append(k + rng.normal(scale=rng.choice([0.0, 1.0, 30.0]), size=(d, d)))
        ps.append(p)
        ss.append(s)
    ss[3] = -ss[3]  # not positive definite: the single search returns None
    ks[5] = ks[5] * np.nan  # not finite: None
    res = search_surfaces(np.array(ks), np.array(ps), np.array(ss))
    for i in range(len(ks)):
        one = search_surface(ks[i], ps[i], ss[i])
        assert (one is None) == (not res.ok[i]), i
        if one is None:
            continue
        assert _close(one.normal, res.normal[i]) and _close(one.tangent, res.tangent[i]), i
        assert _close(one.kappa, res.kappa[i]) and _close(one.gamma, res.gamma[i]), i
        assert _close(one.v_l, res.v_l[i]) and _close(one.distance, res.distance[i]), i
        assert _close(one.gate, res.gate[i]) and one.converged == res.converged[i], i
    assert res.ok.sum() == len(ks) - 2


def test_bad_input_raises_before_any_state_change() -> None:
    with pytest.raises(ValueError, match="n must be"):
        BatchedImpedancePerception(0, 2, 2e-3)
    with pytest.raises(ValueError, match="dim"):
        BatchedImpedancePerception(2, 4, 2e-3)
    with pytest.raises(ValueError, match="halving_distance"):
        BatchedImpedancePerception(2, 2, 2e-3, halving_distance=-1.0)
    b = BatchedImpedancePerception(2, 2, 2e-3)
    with pytest.raises(ValueError, match="shape"):
        b.update(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="active"):
        b.update(np.zeros((2, 2)), np.zeros((2, 2)), np.ones(3, dtype=bool))
    assert b.n_samples.tolist() == [0, 0] and b.time.tolist() == [-2e-3, -2e-3]
    with pytest.raises(ValueError, match="stacks"):
        search_surfaces(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
