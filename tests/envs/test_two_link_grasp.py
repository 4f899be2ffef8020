"""The two-link arm seen at the handle, hand held at one posture, against its docstring.

x_d is held constant (the path is replaced by its start point), the env's multisine excites the
handle, and M, D, K are fitted to the measured force/position response at the excited lines
(least squares on the line amplitudes, no identifier involved) and compared with the env's
ground truth ``J⁻ᵀ X J⁻¹``. The stiff arm (high) matches. The compliant arm (low) shows the
env's grasp spring-damper in series with the hand: its stiffness at the handle is too high,
and a much stiffer grasp (with a physics step small enough to keep it stable) removes that.
"""

from __future__ import annotations

import numpy as np

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.identification import HandImpedanceIdentifier

SECONDS = 20.0


def _hold(env: AdmittanceHandleEnv) -> None:
    x0 = env.path.evaluate(0.0)[0].copy()

    def evaluate(t):
        t = np.asarray(t, dtype=float)
        if t.ndim == 0:
            return x0.copy(), np.zeros(2), np.zeros(2), None
        return np.tile(x0, (len(t), 1)), np.zeros((len(t), 2)), np.zeros((len(t), 2)), None

    env.path.evaluate = evaluate
    env._path_cache = (0, (np.empty((0, 2)),) * 3)


def _hold_run(preset: str, grasp: dict, noise: float = 0.0):
    """Sensor streams (t, x, ẋ, ẍ, u measured, u true, e), the truth, the lines and the config."""
    exc = {"kind": "multisine", "rms": 1.0, "band": (2.0, 8.0), "lines": 12}
    env = AdmittanceHandleEnv(
        human="two_link",
        preset=preset,
        config={"excitation": exc, "force_noise_std": noise, **grasp},
    )
    _hold(env)
    env.reset(seed=0, options={"human_params": {"noise": 0.0, "ff_error": 0.0}})
    rows = []
    for _ in range(round(SECONDS / env.config["agent_dt"])):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        sb = SensorBatch.of(info)
        rows.append(
            (
                sb.t,
                sb.position,
                sb.velocity,
                sb.acceleration,
                sb.force,
                info["truth"].force_true,
                sb.excitation,
            )
        )
    streams = [np.concatenate(c) for c in zip(*rows, strict=True)]
    truth = tuple(info[f"human_{k}_matrix"] for k in ("mass", "damping", "stiffness"))
    return streams, truth, info["excitation_lines"], env.config


def _line_fit(preset: str, grasp: dict) -> tuple[list[np.ndarray], tuple[np.ndarray, ...]]:
    (t, x, _, _, _, u, _), truth, lines, _ = _hold_run(preset, grasp)
    keep = t > 2.0
    t, x, u = t[keep], x[keep], u[keep]
    freqs = np.sort(lines.ravel())
    cols = [np.ones_like(t), t - t.mean()]
    for f in freqs:
        cols += [np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)]
    coef = np.linalg.lstsq(np.array(cols).T, np.hstack([x, u]), rcond=None)[0]
    amp = coef[2::2] - 1j * coef[3::2]  # complex line amplitudes of x (2) and u (2)
    # hand: -U = (K + jω D − ω² M) X, unknowns the upper triangles of M, D, K
    basis = [np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 1.0], [1.0, 0.0]])]
    basis.append(np.array([[0.0, 0.0], [0.0, 1.0]]))
    rows, rhs = [], []
    for f, a in zip(freqs, amp, strict=True):
        w = 2 * np.pi * f
        rows.append(np.array([s * (b @ a[:2]) for s in (-w * w, 1j * w, 1.0) for b in basis]).T)
        rhs.append(-a[2:])
    A, b = np.vstack(rows), np.concatenate(rhs)
    th = np.linalg.lstsq(np.vstack([A.real, A.imag]), np.concatenate([b.real, b.imag]))[0]
    mats = [np.array([[th[i], th[i + 1]], [th[i + 1], th[i + 2]]]) for i in (0, 3, 6)]
    return mats, truth


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_stiff_arm_at_the_handle_is_the_arms():
    (m, d, k), (mt, dt, kt) = _line_fit("high", {})
    assert _rel(k, kt) < 0.03
    assert _rel(d, dt) < 0.03
    assert _rel(m, mt) < 0.03


def test_grasp_in_series_stiffens_the_compliant_arm_and_a_stiff_grasp_removes_it():
    (_, _, k), (_, _, kt) = _line_fit("low", {})
    assert k[0, 0] > 1.1 * kt[0, 0]  # the env's grasp: the series compliance
    assert _rel(k, kt) > 0.08
    rigid = {"grasp_stiffness": 1e6, "grasp_damping": 1000.0, "physics_dt": 2e-4}
    (m, d, k), (mt, dt, kt) = _line_fit("low", rigid)
    assert _rel(k, kt) < 0.03
    assert _rel(d, dt) < 0.03
    assert _rel(m, mt) < 0.02


def test_identifier_told_the_grasp_identifies_the_arm_itself():
    (_, x, v, a, u, _, e), (mt, dt, kt), _, cfg = _hold_run("low", {}, noise=0.05)
    coupling = (cfg["grasp_stiffness"], cfg["grasp_damping"])
    told = HandImpedanceIdentifier(2, cfg["physics_dt"], band=(2.0, 8.0), coupling=coupling)
    plain = HandImpedanceIdentifier(2, cfg["physics_dt"], band=(2.0, 8.0))
    for idf in (told, plain):
        idf.update_batch(x, v, a, u, e)
    est, seen = told.estimate(), plain.estimate()
    assert est.valid and seen.valid
    assert _rel(est.stiffness, kt) < 0.03
    assert _rel(est.damping, dt) < 0.03
    assert _rel(est.mass, mt) < 0.02
    # the pitfall: the impedance at the handle has the grasp in series
    assert seen.stiffness[0, 0] > 1.1 * kt[0, 0]
