"""The humans the AdmittanceHandle accepts (``human=`` name → class) and the impedance presets."""

from __future__ import annotations

from impenv.envs.humans.impedance import ImpedanceHuman
from impenv.envs.humans.no_human import NoHuman
from impenv.envs.humans.protocol import Human
from impenv.envs.humans.two_link import TwoLinkArmHuman

#: ``preset=`` names: Table I's low and high hand impedance (each human maps them onto its own
#: parameters).
PRESETS = ("low", "high")

#: Registry of the humans the env accepts (``human=`` name → class).
HUMANS: dict[str, type[Human]] = {
    "impedance": ImpedanceHuman,
    "two_link": TwoLinkArmHuman,
    "none": NoHuman,
}
