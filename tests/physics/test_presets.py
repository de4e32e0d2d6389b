"""Preset files: the shipped presets, validation messages, writing and reading back (no bpy)."""

import math
import os
import subprocess
import sys

import pytest

from rain_addon.physics import presets as pr
from rain_addon.physics.errors import RainError
from rain_addon.physics.params import RainParams

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PRESETS = os.path.join(ROOT, "presets")

# Category ranges (mm/h) from ../shared/notes/rain-physics.md; a preset must sit inside its own.
RAIN_RANGES = {
    "rain_jma_weak": (0.0, 3.0),            # 弱い雨 < 3
    "rain_jma_fairly_heavy": (10.0, 20.0),  # やや強い雨
    "rain_jma_heavy": (20.0, 30.0),         # 強い雨
    "rain_jma_intense": (30.0, 50.0),       # 激しい雨
    "rain_jma_very_intense": (50.0, 80.0),  # 非常に激しい雨
    "rain_jma_torrential": (80.0, 500.0),   # 猛烈な雨 >= 80
    "rain_ams_light": (0.0, 2.5),
    "rain_ams_moderate": (2.6, 7.6),
    "rain_ams_heavy": (7.6, 500.0),
    "rain_paper_namiame_4mmh": (4.0, 4.0),
}
TOKYO_LAT = 35.6895
DECLINATION = 23.44


def _gensky(alpha_deg: float) -> float:
    return 300.0 + 21000.0 * math.sin(math.radians(alpha_deg))


def _twilight(depression: float) -> float:
    """Overcast twilight lux with the sun ``depression`` degrees below the horizon (3 or 12):
    the AMS Glossary's clear-sky values (means of its ranges: 497.5 lux at sunset, 2.75 at 6
    degrees down, 0.008 at 12), geometric between 0 and 6 degrees, times Radiance gensky's
    overcast sky at sunset (300 lux) over the clear one."""
    clear = {3.0: math.sqrt(497.5 * 2.75), 12.0: 0.008}[depression]
    return clear * 300.0 / 497.5


SKY_VALUES = {
    "sky_dusk_street": _twilight(3.0),                                  # ~22 lux
    "sky_night_street": _twilight(12.0),                                # ~0.005 lux
    "sky_overcast_very_dark": 2000.0,
    "sky_overcast_dark": 5000.0,
    "sky_overcast_normal": 15000.0,
    "sky_overcast_bright": 20000.0,
    "sky_tokyo_winter_noon": _gensky(90 - TOKYO_LAT - DECLINATION),    # ~11.1 klx
    "sky_tokyo_equinox_noon": _gensky(90 - TOKYO_LAT),                 # ~17.4 klx
    "sky_tokyo_summer_noon": _gensky(90 - TOKYO_LAT + DECLINATION),    # ~20.8 klx
    "sky_sun_altitude_10": _gensky(10),
    "sky_sun_altitude_30": _gensky(30),
    "sky_sun_altitude_60": _gensky(60),
}


def test_presets_never_import_bpy():
    code = ("import sys; import rain_addon.physics.presets as p; "
            "p.discover([sys.argv[1]]); print('bpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code, PRESETS], cwd=ROOT, capture_output=True,
                       text=True, check=True)
    assert r.stdout.strip() == "False"


def test_every_shipped_preset_loads_and_is_listed():
    files = sorted(f[:-5] for f in os.listdir(PRESETS) if f.endswith(".toml"))
    assert files == sorted(set(RAIN_RANGES) | set(SKY_VALUES))
    assert all(f.isascii() for f in files)
    found = pr.discover([PRESETS])
    assert sorted(p.id for p in found) == files
    assert pr.discover_errors([PRESETS]) == []
    # rain presets first, in order of rate; then sky presets in order of brightness
    kinds = [p.kind for p in found]
    assert kinds == ["rain"] * len(RAIN_RANGES) + ["sky"] * len(SKY_VALUES)
    rates = [p.settings["rain_rate"] for p in found if p.kind == "rain"]
    assert rates == sorted(rates)


@pytest.mark.parametrize("fid", sorted(RAIN_RANGES))
def test_rain_presets_sit_in_their_category(fid):
    p = pr.load_preset(os.path.join(PRESETS, fid + ".toml"))
    lo, hi = RAIN_RANGES[fid]
    assert p.kind == "rain" and set(p.settings) == {"rain_rate"}
    assert lo <= p.settings["rain_rate"] <= hi
    assert p.description and p.source


@pytest.mark.parametrize("fid", sorted(SKY_VALUES))
def test_sky_presets_match_their_source(fid):
    p = pr.load_preset(os.path.join(PRESETS, fid + ".toml"))
    assert p.kind == "sky" and set(p.settings) == {"sky_illuminance"}
    want = SKY_VALUES[fid]
    assert p.settings["sky_illuminance"] == pytest.approx(want, abs=min(0.5, 0.01 * want))


def test_tokyo_seasons_in_order():
    e = [pr.load_preset(os.path.join(PRESETS, f"sky_tokyo_{s}_noon.toml")).settings[
        "sky_illuminance"] for s in ("winter", "equinox", "summer")]
    # noon sun altitude 90 - latitude + declination (0 at the equinoxes, +-23.44 at the
    # solstices), through Radiance gensky's 300 + 21000 sin(alpha), to the nearest lux
    assert e == [round(_gensky(90 - TOKYO_LAT + d)) for d in (-DECLINATION, 0.0, DECLINATION)]
    assert e == sorted(e)


def test_japanese_labels_and_paper_preset():
    p = pr.find_preset("rain_paper_namiame_4mmh", [PRESETS])
    assert "並雨" in p.name and p.settings == {"rain_rate": 4.0}
    assert pr.find_preset("JMA heavy rain (強い雨)", [PRESETS]).id == "rain_jma_heavy"


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


HEAD = '[preset]\nname = "x"\nkind = "rain"\n\n[settings]\n'


@pytest.mark.parametrize("body, words", [
    ("rain_rat = 4.0\n", ["bad.toml", "unknown setting 'rain_rat'"]),
    ("rain_rate = 600.0\n", ["bad.toml", "'rain_rate'", "out of range", "mm/h"]),
    ("rain_rate = -1\n", ["bad.toml", "'rain_rate'", "out of range"]),
    ("rain_rate = \"4\"\n", ["bad.toml", "'rain_rate'", "must be a number"]),
    ("rain_rate = true\n", ["bad.toml", "'rain_rate'", "must be a number"]),
    ("rain_rate = nan\n", ["bad.toml", "'rain_rate'", "out of range"]),
    ("direction_count = 64.0\n", ["bad.toml", "'direction_count'", "integer"]),
    ("direction_count = 0\n", ["bad.toml", "'direction_count'", "out of range"]),
    ("seed = -3\n", ["bad.toml", "'seed'", "out of range"]),
    ("method = \"FANCY\"\n", ["bad.toml", "'method'", "PHYSICAL"]),
    ("wind = [1.0]\n", ["bad.toml", "'wind'", "two numbers"]),
    ("wind = [1.0, 300.0]\n", ["bad.toml", "'wind'", "100"]),
    ("", ["bad.toml", "empty"]),
])
def test_bad_settings_are_refused_naming_file_and_key(tmp_path, body, words):
    with pytest.raises(RainError) as e:
        pr.load_preset(_write(tmp_path, HEAD + body))
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize("text, words", [
    ('[preset]\nname = "x"\nkind = "fog"\n[settings]\nrain_rate = 1.0\n', ["'preset.kind'", "fog"]),
    ('[preset]\nkind = "rain"\n[settings]\nrain_rate = 1.0\n', ["missing 'preset.name'"]),
    ('[preset]\nname = "x"\nkind = "rain"\ncolour = 3\n[settings]\nrain_rate = 1.0\n',
     ["'preset.colour'"]),
    ('[settings]\nrain_rate = 1.0\n', ["missing [preset]"]),
    (HEAD + "rain_rate = 1.0\n[extra]\na = 1\n", ["[extra]"]),
    (HEAD + "rain_rate = = 1\n", ["not valid TOML"]),
])
def test_bad_headers_and_syntax_are_refused(tmp_path, text, words):
    with pytest.raises(RainError) as e:
        pr.load_preset(_write(tmp_path, text))
    assert str(e.value).startswith("bad.toml:")
    for w in words:
        assert w in str(e.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(RainError, match="nope.toml: cannot read"):
        pr.load_preset(str(tmp_path / "nope.toml"))
    with pytest.raises(RainError, match="no preset named 'drizzle'.*rain_jma_heavy"):
        pr.find_preset("drizzle", [PRESETS])
    _write(tmp_path, HEAD + "rain_rate = 900.0\n", "broken.toml")
    with pytest.raises(RainError, match="broken.toml: 'rain_rate' = 900.0 mm/h is out of range"):
        pr.find_preset("broken", [str(tmp_path)])


def test_merge_checks_the_whole_set(tmp_path):
    p = pr.load_preset(_write(tmp_path, HEAD + "drop_min_diameter = 7.0\n"))
    with pytest.raises(RainError, match="bad.toml: drop_min_diameter must be smaller"):
        pr.merged_params(RainParams(), p)
    q = pr.load_preset(_write(tmp_path, HEAD + "rain_rate = 25\nwind = [1, -2]\n", "ok.toml"))
    m = pr.merged_params(RainParams(sky_illuminance=5000.0), q)
    assert (m.rain_rate, m.wind, m.sky_illuminance) == (25.0, (1.0, -2.0), 5000.0)
    assert isinstance(q.settings["rain_rate"], float)


def test_dump_round_trips_every_field(tmp_path):
    base = RainParams(rain_rate=12.5, wind=(1.5, -0.25), method="CONVENTIONAL", seed=7,
                      direction_count=96, map_exact=False)
    settings = {k: getattr(base, k) for k in pr.KIND_KEYS["full"]}
    text = pr.dump_preset('My "wet" day\\', "full", settings, description="línea 1\nline 2")
    p = pr.parse_preset(text, "mine.toml")
    assert p.name == 'My "wet" day\\' and p.description == "línea 1\nline 2"
    assert pr.merged_params(RainParams(), p) == base
    with pytest.raises(RainError, match="'rain_rate'"):
        pr.dump_preset("x", "rain", {"rain_rate": 1e9})
    with pytest.raises(RainError, match="kind"):
        pr.dump_preset("x", "weather", {"rain_rate": 1.0})
    assert "map_exact = false" in text
    with pytest.raises(RainError, match="'map_exact' must be true or false"):
        pr.dump_preset("x", "full", {"map_exact": 1})


def test_kind_keys_are_real_fields():
    fields = set(pr.setting_keys())
    for keys in pr.KIND_KEYS.values():
        assert set(keys) <= fields
    assert set(pr.KIND_KEYS["full"]) == fields


def test_safe_file_id():
    assert pr.safe_file_id("My Rain  #2!") == "my_rain_2"
    assert pr.safe_file_id("強い雨") == "preset"


# --- Discovery: one bad file never breaks the others -------------------------------------------

GOOD = HEAD + "rain_rate = 7.0\n"
#: Nested 5,000 deep: deeper than Python's recursion limit (1,000) allows tomllib to parse.
DEEP = HEAD + "rain_rate = " + "[" * 5000 + "]" * 5000 + "\n"


def _scan_in_subprocess(folder, timeout=60):
    """discover/discover_errors/find_preset in a fresh process (a hang fails by the timeout
    instead of hanging the test run): the ids found, the errors, and the lookup of 'good'."""
    code = ("import sys, json; import rain_addon.physics.presets as p; f = [sys.argv[1]]; "
            "print(json.dumps([[x.id for x in p.discover(f)], p.discover_errors(f), "
            "p.find_preset('good', f).settings]))")
    r = subprocess.run([sys.executable, "-c", code, str(folder)], cwd=ROOT, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]
    import json
    return json.loads(r.stdout)


def test_a_fifo_named_toml_is_skipped_with_a_warning_naming_it(tmp_path):
    _write(tmp_path, GOOD, "good.toml")
    os.mkfifo(tmp_path / "pipe.toml")     # nobody writes to it: opening it to read would block
    (tmp_path / "folder.toml").mkdir()
    ids, errors, settings = _scan_in_subprocess(tmp_path)
    assert ids == ["good"] and settings == {"rain_rate": 7.0}
    assert sorted(e.split(":")[0] for e in errors) == ["folder.toml", "pipe.toml"], errors
    assert all("not a regular file" in e for e in errors), errors


def test_a_deeply_nested_file_is_skipped_with_a_warning_naming_it(tmp_path):
    _write(tmp_path, GOOD, "good.toml")
    _write(tmp_path, DEEP, "deep.toml")
    # the same nesting as dotted table names: tomllib parses those, the message must still print
    _write(tmp_path, HEAD.replace("[settings]\n", "") + "[settings.rain_rate" + ".a" * 5000
           + "]\n", "dotted.toml")
    ids, errors, settings = _scan_in_subprocess(tmp_path)
    assert ids == ["good"] and settings == {"rain_rate": 7.0}
    by_file = {e.split(":")[0]: e for e in errors}
    assert set(by_file) == {"deep.toml", "dotted.toml"}, errors
    assert "nested too deeply" in by_file["deep.toml"]
    assert "'rain_rate' must be a number" in by_file["dotted.toml"]
    assert all(len(e) < 300 for e in errors)   # one short line each, not 5,000 levels printed
    with pytest.raises(RainError, match="deep.toml: not a preset: nested too deeply"):
        pr.find_preset("deep", [str(tmp_path)])    # a lookup by its name says why


@pytest.mark.parametrize("body, words", [
    # an integer no float can hold (float(10**400) overflows): out of range, not OverflowError
    ("rain_rate = 1" + "0" * 400 + "\n", ["'rain_rate'", "out of range"]),
    ("wind = [0, 1" + "0" * 400 + "]\n", ["'wind'", "must be within"]),
    ("seed = 1" + "0" * 400 + "\n", ["'seed'", "out of range"]),
    # more digits than Python converts (4300): tomllib raises ValueError, not a TOML error
    ("seed = 1" + "0" * 5000 + "\n", ["not valid TOML"]),
])
def test_numbers_beyond_float_are_refused_naming_the_key(tmp_path, body, words):
    with pytest.raises(RainError) as e:
        pr.load_preset(_write(tmp_path, HEAD + body))
    assert str(e.value).startswith("bad.toml:") and len(str(e.value)) < 300, str(e.value)
    for w in words:
        assert w in str(e.value)


def test_a_file_too_large_to_be_a_preset_is_not_read_whole(tmp_path):
    # valid TOML: a comment of MAX_BYTES after a good preset; refused for its size alone
    _write(tmp_path, GOOD + "#" + "x" * pr.MAX_BYTES + "\n", "huge.toml")
    _write(tmp_path, GOOD, "good.toml")
    assert [p.id for p in pr.discover([str(tmp_path)])] == ["good"]
    (err,) = pr.discover_errors([str(tmp_path)])
    assert err.startswith("huge.toml: cannot read preset: larger than")
