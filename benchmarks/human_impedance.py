"""Perturbation test of the simulated humans' hand impedance, compared with Table I.

Run: ``python benchmarks/human_impedance.py``. For each human model and preset,
:func:`impenv.envs.perturbation.perturbation_test` runs one repetition of the paper path
twice (noise-free, same seed), once with smooth random force perturbations of the handle, and
fits Δu = -M Δẍ - D Δẋ - K Δx in 0.96 s windows. The table lists the mean (std over windows)
of the identified damping and stiffness diagonals, Table I of Medina et al. and the % error.
Both humans use their nominal parameters (impedance: Table I values; two-link: u_CNS =
``ARM_U_CNS``). Acceptance: two-link within ±30 % of Table I; impedance human within 5 % of its
configured values (which are Table I's).
"""

from __future__ import annotations

import numpy as np

from impenv.envs.humans import ARM_U_CNS, IMPEDANCE_HAND_MASS, TABLE_I
from impenv.envs.perturbation import perturbation_test


def main() -> None:
    cols = ("d_x", "d_y", "k_x", "k_y")
    units = "damping Ns/m, stiffness N/m"
    print(f"Hand impedance by perturbation test ({units}); measured mean (std) | Table I | error")
    header = f"{'human':10s} {'preset':6s} " + " ".join(f"{c:>26s}" for c in cols) + f" {'R²':>6s}"
    print(header)
    print("-" * len(header))
    worst = {}
    for human in ("impedance", "two_link"):
        for preset in ("low", "high"):
            if human == "impedance":
                params = {
                    "mass": IMPEDANCE_HAND_MASS,
                    "damping": TABLE_I[preset]["damping"],
                    "stiffness": TABLE_I[preset]["stiffness"],
                    "ff_error": 0.0,
                }
            else:
                params = {"u_cns": ARM_U_CNS, "ff_error": 0.0}
            r = perturbation_test(human, preset, seed=0, human_params=params)
            meas = np.concatenate([r.damping, r.stiffness])
            std = np.concatenate([r.damping_std, r.stiffness_std])
            paper = np.concatenate([TABLE_I[preset]["damping"], TABLE_I[preset]["stiffness"]])
            err = 100.0 * (meas / paper - 1.0)
            worst[(human, preset)] = float(np.max(np.abs(err)))
            cells = [
                f"{m:7.2f} ({s:5.2f}) |{p:7.2f} |{e:+5.1f}%"
                for m, s, p, e in zip(meas, std, paper, err, strict=True)
            ]
            print(
                f"{human:10s} {preset:6s} " + " ".join(f"{c:>26s}" for c in cells) + f" {r.r2:6.3f}"
            )
    print()
    print(
        "max |error| vs Table I: " + ", ".join(f"{h}/{p} {v:.1f}%" for (h, p), v in worst.items())
    )
    ok_arm = all(v <= 30.0 for (h, _), v in worst.items() if h == "two_link")
    ok_imp = all(v <= 5.0 for (h, _), v in worst.items() if h == "impedance")
    print(
        f"two_link within ±30 %: {'yes' if ok_arm else 'NO'}; impedance within 5 %: "
        f"{'yes' if ok_imp else 'NO'}"
    )


if __name__ == "__main__":
    main()
