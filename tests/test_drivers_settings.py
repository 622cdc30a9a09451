"""Driver settings: every key each built-in driver accepts is in its schema, and a bad value is
refused with its key and what was expected - by `check_settings`, by the driver itself, and by
`connect` naming the rig file and `devices.NAME.settings.KEY`."""

from __future__ import annotations

import inspect
import math

import pytest

from calib import InputError
from drivers.can_transport import CanTransport
from drivers.clock import ScaledClock
from drivers.registry import TRANSPORT_KIND, check_settings, factory, schema
from drivers.serial_transport import SerialTransport
from drivers.settings import SettingsError
from tests.conftest import ROOT


def keywords(driver: str) -> set[str]:
    make = factory(driver)
    target = make.__init__ if inspect.isclass(make) else make
    target = inspect.unwrap(target)
    return {
        p.name for p in inspect.signature(target).parameters.values() if p.kind is p.KEYWORD_ONLY
    }


@pytest.mark.parametrize("driver", sorted(TRANSPORT_KIND))
def test_the_schema_covers_every_setting(driver: str) -> None:
    found = schema(driver)
    assert found is not None and set(found) == keywords(driver)


def test_the_example_rig_settings_pass() -> None:
    from daq.rigfile import load_rig

    rig = load_rig(ROOT / "examples" / "rig.toml")
    for dev in rig.spec.devices.values():
        check_settings(dev.driver, dev.settings)


BAD = [
    ("ds3002-encoder", {"rate_hz": 0}, "rate_hz", "got 0, expected a finite number > 0"),
    ("ds3002-encoder", {"rate_hz": -5.0}, "rate_hz", "> 0"),
    ("ds3002-encoder", {"rate_hz": math.nan}, "rate_hz", "got nan"),
    ("ds3002-encoder", {"rate_hz": math.inf}, "rate_hz", "got inf"),
    ("ds3002-encoder", {"rate_hz": 1e9}, "rate_hz", "<= 100000"),
    ("ds3002-encoder", {"rate_hz": "1000"}, "rate_hz", "got '1000'"),
    ("ds3002-encoder", {"rate_hz": True}, "rate_hz", "(a boolean)"),
    ("ds3002-encoder", {"lead_m": 0}, "lead_m", "expected a finite number > 0"),
    ("ds3002-encoder", {"stale_periods": 0}, "stale_periods", "expected a finite number >= 1"),
    ("ds3002-encoder", {"stale_periods": -3}, "stale_periods", ">= 1"),
    ("ds3002-encoder", {"lines_per_rev": 0}, "lines_per_rev", "an integer >= 1"),
    ("ds3002-encoder", {"lines_per_rev": 62.5}, "lines_per_rev", "an integer >= 1"),
    ("ds3002-encoder", {"quadrature": 3}, "quadrature", "one of 1, 2, 4"),
    ("ds3002-encoder", {"counter_bits": 33}, "counter_bits", "an integer in 1..32"),
    ("ds3002-encoder", {"offsets_m": [0.0, "x"]}, "offsets_m", "entry 2"),
    ("ds3002-encoder", {"channels": ["a", "a"]}, "channels", "distinct"),
    ("ds3002-encoder", {"channels": [f"s{i}" for i in range(7)]}, "channels", "1..6"),
    ("ds3002-encoder", {"max_step_m": 0.0}, "max_step_m", "> 0"),
    ("ds3002-encoder", {"rate": 1000}, "rate", "unknown setting, expected one of"),
    ("ds3001-rotary", {"offset_rad": math.inf}, "offset_rad", "a finite number"),
    ("ds3001-rotary", {"channel": ""}, "channel", "a non-empty string"),
    ("ds2002-inclinometer", {"scale_v_per_g": 0}, "scale_v_per_g", "> 0"),
    ("ds2002-inclinometer", {"bias_v": {"alpha": "x"}}, "bias_v", "alpha: got 'x'"),
    ("ds2002-inclinometer", {"law": "cubic"}, "law", "one of 'sine', 'linear'"),
    ("ds2002-inclinometer", {"adc_bits": 24}, "adc_bits", "an integer in 2..16"),
    ("ds2002-inclinometer", {"stuck_samples": -1}, "stuck_samples", "an integer >= 0"),
    ("ds2002-inclinometer", {"signals": {"alpha": "CH4"}}, "signals", "alpha: got 'CH4'"),
    ("ds2002-inclinometer", {"range_v": 0}, "range_v", "> 0"),
    ("pml1000-lvdt", {"update_hz": 0}, "update_hz", "> 0"),
    ("pml1000-lvdt", {"range_m": -0.0127}, "range_m", "> 0"),
    ("ds2002-lvdt-analog", {"volts_per_m": 0}, "volts_per_m", "other than 0"),
    ("ds2002-lvdt-analog", {"signal": "CH9"}, "signal", "one of 'CH1', 'CH2', 'CH3'"),
    ("can-servo-axes", {"n_axes": 7}, "n_axes", "an integer in 1..6"),
    ("can-servo-axes", {"status_hz": -1}, "status_hz", "> 0"),
]


@pytest.mark.parametrize(("driver", "settings", "key", "words"), BAD)
def test_bad_settings_are_refused_with_their_key(driver, settings, key, words) -> None:
    with pytest.raises(SettingsError) as info:
        check_settings(driver, settings)
    assert info.value.key == key
    assert str(info.value).startswith(f"{key}: ") and words in str(info.value), str(info.value)


def test_unknown_driver() -> None:
    with pytest.raises(KeyError, match="unknown driver 'ds9999'"):
        check_settings("ds9999", {})


def transport_for(driver: str):
    clock = ScaledClock()
    if TRANSPORT_KIND[driver] == "serial":
        return SerialTransport("t", "/nonexistent", clock), clock
    return CanTransport("t", {"interface": "virtual", "channel": "settings-test"}, clock), clock


@pytest.mark.parametrize(("driver", "settings", "key", "words"), BAD)
def test_drivers_refuse_bad_settings_themselves(driver, settings, key, words) -> None:
    transport, clock = transport_for(driver)
    with pytest.raises(SettingsError) as info:
        factory(driver)("dev", transport, clock, **settings)
    assert info.value.key == key


@pytest.mark.parametrize(
    ("driver", "settings", "key"),
    [
        ("ds3002-encoder", {"offsets_m": [0.0, 0.0]}, "offsets_m"),  # 2 offsets, 6 channels
        ("ds2002-inclinometer", {"bias_v": {"alpha": 0.0}}, "bias_v"),  # no beta
        (
            "ds2002-inclinometer",
            {"scale_v_per_g": {"alpha": 10, "beta": 10, "x": 1}},
            "scale_v_per_g",
        ),
        ("ds2002-inclinometer", {"signals": {"alpha": "CH1", "beta": "CH1"}}, "signals"),
    ],
)
def test_settings_that_disagree_with_each_other(driver, settings, key) -> None:
    check_settings(driver, settings)  # each value is fine by itself
    transport, clock = transport_for(driver)
    with pytest.raises(SettingsError) as info:
        factory(driver)("dev", transport, clock, **settings)
    assert info.value.key == key


async def test_connect_names_the_device_and_the_key(tmp_path) -> None:
    from daq.rig_runtime import connect
    from daq.rigfile import load_rig

    rig = load_rig(ROOT / "examples" / "rig.toml")
    rig.spec.devices["sliders"].settings["rate_hz"] = 0.0
    with pytest.raises(InputError) as info:
        await connect(rig)
    assert info.value.key == "devices.sliders.settings.rate_hz"
    assert "expected a finite number > 0" in str(info.value)
