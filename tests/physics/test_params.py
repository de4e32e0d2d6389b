"""Settings validation: NaN, infinities, negatives and unknown choices are refused."""

import pytest

from rain_addon.physics.errors import RainError
from rain_addon.physics.params import RainParams


@pytest.mark.parametrize("field,value", [
    ("rain_rate", float("nan")), ("rain_rate", -1.0), ("sky_illuminance", float("inf")),
    ("lattice_spacing", 0.0), ("direction_count", 0), ("aerosol_extinction", -0.1),
    ("extinction_model", "CUBIC"), ("drop_min_diameter", 7.0), ("map_exact", 1),
])
def test_bad_values_refused_with_the_field_named(field, value):
    with pytest.raises(RainError) as e:
        RainParams(**{field: value})
    assert field.split("_")[0] in str(e.value)


def test_wind_must_be_finite():
    with pytest.raises(RainError):
        RainParams(wind=(float("nan"), 0.0))


def test_digest_depends_on_named_fields_only():
    a, b = RainParams(rain_rate=4.0, drop_k=0.1), RainParams(rain_rate=4.0, drop_k=0.2)
    assert a.digest(("rain_rate",)) == b.digest(("rain_rate",))
    assert a.digest() != b.digest()
