"""Surface materials: presets from the paper, validation, series stiffness."""

import math
import pickle

import pytest

from impenv.envs.surfaces import PRESETS, Surface, get_surface


def test_presets_match_paper() -> None:
    acrylic, file, sponge = (get_surface(n) for n in ("acrylic", "file", "sponge"))
    assert acrylic.rigid and file.rigid and not sponge.rigid
    assert (acrylic.friction, file.friction, sponge.friction) == (0.15, 0.45, 0.41)
    assert sponge.nominal_stiffness == 260.0
    assert math.isinf(acrylic.nominal_stiffness)


def test_series_stiffness_through_soft_finger() -> None:
    # paper section IV: 260 * 700 / (260 + 700) ≈ 189 N/m; rigid surfaces give the finger's 700
    assert get_surface("sponge").series_stiffness(700.0) == pytest.approx(189.583, abs=1e-3)
    assert get_surface("file").series_stiffness(700.0) == 700.0
    assert Surface(friction=0.2, stiffness=math.inf).rigid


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
