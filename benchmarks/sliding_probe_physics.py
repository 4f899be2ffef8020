"""SlidingProbe physics against the paper's experiment: one zero-action stroke per case.

Prints, for the six paper cases (acrylic, file, sponge × 0°, 30°): the peak contact force
(target 1.8 ± 0.3 N), the sliding friction ratio |f_t| / f_n from the true contact force
(target μ ± 0.02), the contact duration and sliding speed; the sponge's static stiffness
(target 260 N/m ± 5 %) and the rigid penetration at 1.8 N (target < 0.5 mm); then the
Butterworth sensor filter's measured gains (target −3 dB ± 0.5 at 50 Hz, < −40 dB at 200 Hz).
Run: ``python benchmarks/sliding_probe_physics.py``.
"""

from __future__ import annotations

import time

import numpy as np

from impenv.contracts import ProbeTruth
from impenv.envs.press_test import press_test
from impenv.envs.sensors import ButterworthLowPass
from impenv.envs.sliding_probe import SlidingProbeEnv

CASES = [(m, a) for m in ("acrylic", "file", "sponge") for a in (0.0, 30.0)]


def stroke(material: str, angle: float, seed: int = 0) -> dict[str, float]:
    """Peak force, friction ratio while sliding, contact time and slide length of one stroke."""
    env = SlidingProbeEnv(surface=material, angle=angle)
    _, info = env.reset(seed=seed)
    n, tan, mu = info["surface_normal"], info["surface_tangent"], info["friction"]
    c = env.config
    f, v, gap, t = [], [], [], []
    for _ in range(round((c["stroke_duration"] + 2 * c["hold_duration"]) / c["agent_dt"])):
        *_, info = env.step(np.zeros(2))
        truth = ProbeTruth.of(info)
        f.append(truth.force)
        v.append(truth.velocity)
        gap.append(truth.gap)
        t.append(truth.t)
    f, v, gap, t = (np.concatenate(a) for a in (f, v, gap, t))
    f_n, f_t, v_t = -f @ n, f @ tan, v @ tan
    sliding = (f_n > 0.2) & (np.abs(v_t) > 1e-3)
    inside = np.flatnonzero(gap < 0)
    return {
        "mu": mu,
        "peak": float(np.max(np.linalg.norm(f, axis=1))),
        "ratio": float(np.median(np.abs(f_t[sliding]) / f_n[sliding])),
        "contact": float(t[inside[-1]] - t[inside[0]]),
        "speed": float(np.median(np.abs(v_t[inside]))),
    }


def press_stiffness(angle: float, depth: float = 0.012) -> float:
    """Sponge static stiffness (N/m): normal force over penetration at rest (sensor readings)."""
    f_n, penetration = press_test("sponge", angle, depth)
    return f_n / penetration


def filter_gain_db(freq: float, fs: float = 500.0) -> float:
    """Steady-state gain (dB) of the sensor Butterworth (4th order, 50 Hz) at ``freq`` Hz."""
    lp = ButterworthLowPass(4, 50.0, fs)
    tt = np.arange(int(4 * fs)) / fs
    x = np.sin(2 * np.pi * freq * tt)[:, None]
    y = np.concatenate([lp(chunk) for chunk in np.array_split(x, len(x) // 5)])
    half = len(tt) // 2
    return float(20 * np.log10(np.std(y[half:]) / np.std(x[half:])))


def main() -> None:
    t0 = time.perf_counter()
    print("case          peak |f| N  (1.8±0.3)  |f_t|/f_n  μ (±0.02)  contact s  slide speed m/s")
    for material, angle in CASES:
        r = stroke(material, angle)
        peak_ok = "yes" if abs(r["peak"] - 1.8) <= 0.3 else "NO"
        mu_ok = "yes" if abs(r["ratio"] - r["mu"]) <= 0.02 else "NO"
        print(
            f"{material:8s}{angle:4.0f}°  {r['peak']:10.3f}  {peak_ok:>9s}  {r['ratio']:9.4f}"
            f"  {r['mu']:4.2f} {mu_ok:>4s}  {r['contact']:9.2f}  {r['speed']:15.4f}"
        )
    for angle in (0.0, 30.0):
        k = press_stiffness(angle)
        print(f"sponge static stiffness at {angle:.0f}°: {k:.1f} N/m (260 ± 5 %: "
              f"{'yes' if abs(k / 260 - 1) <= 0.05 else 'NO'})")  # fmt: skip
    for material, angle in CASES[:4]:
        f_n, pen = press_test(material, angle, 1.8 / 200.0)  # PD target 9 mm deep: ≈ 1.8 N
        print(f"{material} {angle:.0f}° penetration at {f_n:.2f} N: {pen * 1e3:.3f} mm "
              f"(< 0.5 mm: {'yes' if pen < 0.5e-3 else 'NO'})")  # fmt: skip
    for freq, ok in ((5.0, None), (50.0, lambda g: abs(g + 3) <= 0.5), (200.0, lambda g: g < -40)):
        g = filter_gain_db(freq)
        verdict = "" if ok is None else ("  yes" if ok(g) else "  NO")
        print(f"Butterworth gain at {freq:5.0f} Hz: {g:7.2f} dB{verdict}")
    print(f"[runtime {time.perf_counter() - t0:.1f} s]")


if __name__ == "__main__":
    main()
