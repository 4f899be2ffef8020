"""Surface materials: presets from the paper, validation; series stiffness helper."""

import math
import pickle

import pytest

from impenv.envs.surfaces import PRESETS, Surface, get_surface, series_stiffness


def test_presets_match_paper() -> None:
    acrylic, file, sponge = (get_surface(n) for n in ("acrylic", "file", "sponge"))
    assert acrylic.rigid and file.rigid and not sponge.rigid
    assert (acrylic.friction, file.friction, sponge.friction) == (0.15, 0.45, 0.41)
    assert sponge.nominal_stiffness == 260.0
    assert math.isinf(acrylic.nominal_stiffness)


def test_series_stiffness_closed_form() -> None:
    # paper section IV: 260 * 700 / (260 + 700) ≈ 189.6 N/m through the 700 N/m soft finger
    assert series_stiffness(260.0, 700.0) == pytest.approx(260.0 * 700.0 / 960.0, rel=1e-12)
    assert series_stiffness(260.0, 700.0) == pytest.approx(189.583, abs=1e-3)
    # the env's 5e4 N/m "rigid" penalty contact through the finger: 690.3 N/m
    assert series_stiffness(5e4, 700.0) == pytest.approx(5e4 * 700.0 / 50700.0, rel=1e-12)
    assert series_stiffness(5e4, 700.0) == pytest.approx(690.335, abs=1e-3)
    # a truly rigid spring in series gives the other one (inf-safe, no NaN)
    assert series_stiffness(math.inf, 700.0) == 700.0
    assert series_stiffness(700.0, math.inf) == 700.0
    assert series_stiffness(math.inf, math.inf) == math.inf
    assert series_stiffness(300.0, 600.0) == pytest.approx(200.0, rel=1e-12)  # symmetric
    assert series_stiffness(600.0, 300.0) == pytest.approx(200.0, rel=1e-12)
    assert Surface(friction=0.2, stiffness=math.inf).rigid


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan])
def test_series_stiffness_rejects_nonpositive(bad: float) -> None:
    with pytest.raises(ValueError, match="k_a"):
        series_stiffness(bad, 700.0)
    with pytest.raises(ValueError, match="k_b"):
        series_stiffness(700.0, bad)


def test_custom_surface_passes_through_and_pickles() -> None:
    s = Surface(friction=0.3, stiffness=500.0, damping=2.0, name="rubber")
    assert get_surface(s) is s
    assert pickle.loads(pickle.dumps(s)) == s


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"friction": -0.1}, "friction"),
        ({"friction": math.nan}, "friction"),
        ({"friction": math.inf}, "friction"),
        ({"friction": 0.2, "stiffness": 0.0}, "stiffness"),
        ({"friction": 0.2, "stiffness": -5.0}, "stiffness"),
        ({"friction": 0.2, "stiffness": math.nan}, "stiffness"),
        ({"friction": 0.2, "stiffness": 100.0, "damping": -1.0}, "damping"),
    ],
)
def test_invalid_surface_raises_naming_parameter(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        Surface(**kwargs)


@pytest.mark.parametrize("bad", ["glass", "", 3, None])
def test_unknown_material_raises(bad: object) -> None:
    with pytest.raises(ValueError, match="surface") as exc:
        get_surface(bad)  # type: ignore[arg-type]
    for name in PRESETS:
        assert name in str(exc.value)
