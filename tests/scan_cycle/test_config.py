"""Config loading: the documented minimal file works, every bad input is a ConfigError."""

import pytest

from scan_cycle.config import DEFAULT_TOML, ConfigError, load_config, parse_config

MINIMAL = DEFAULT_TOML
GAIN1 = "[plant]\ngain = 1.0\nlags = [1.0]\ndelay = 1.0\n"


def test_minimal_config_takes_defaults():
    cfg = parse_config(MINIMAL)
    assert cfg.scan.sample_time == 0.01
    assert cfg.tuner.sample_time == 0.01
    assert cfg.tuner.relay_amplitude == 0.1
    assert cfg.plant.num == (2.0,) and cfg.plant.den == (20.0, 12.0, 1.0)
    assert cfg.plant.delay == 3.0
    assert cfg.process.noise_std == 0.0 and cfg.process.seed == 0
    assert cfg.tuner.rule == "simc" and cfg.tuner.refine


def test_default_is_paper_plant1():
    cfg = load_config(None)
    assert cfg.plant.gain == 2.0 and cfg.plant.delay == 3.0


def test_factored_form_and_noise_keys():
    cfg = parse_config(
        "[plant]\ngain = 1.5\nlags = [10.0, 8.0]\nleads = [1.5]\ndelay = 3.0\n"
        "noise_std = 0.01\nseed = 4\n"
    )
    assert cfg.plant.gain == pytest.approx(1.5)
    assert cfg.plant.num == pytest.approx((2.25, 1.5))
    assert cfg.process.noise_std == 0.01 and cfg.process.seed == 4


BAD = [
    (
        "[plant]\nnum = [1.0]\nden = [10.0, 1.0]\ndelay = 1.0\nspeed = 3\n",
        "unknown key [plant] speed",
    ),
    (
        "[scan]\nsample_time = -0.01\n[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n",
        "[scan] sample_time must be greater than 0",
    ),
    ("[plant]\nnum = [1.0]\nden = [10.0, -1.0]\ndelay = 1.0\n", "unstable"),
    ("[plant]\nnum = [1.0]\nden = [10.0, 1.0]\n", "[plant] delay is required"),
    ("[plant]\nnum = [1.0]\nden = [10.0, 0.0, 0.0]\ndelay = 1.0\n", "more than one pole at 0"),
    ("[plant]\ngain = 1.0\nintegrating = 1\ndelay = 1.0\n",
     "integrating must be true or false"),
    (GAIN1 + "quantization = -0.1\n", "quantization must be at least 0"),
    (GAIN1 + "spike_rate = 1.5\n", "spike_rate is a probability"),
    (GAIN1 + "spike_amplitude = -1\n", "spike_amplitude must be"),
    (GAIN1 + "drift = nan\n", "drift must be a finite number"),
    (GAIN1 + "rate_limit = -5\n", "rate_limit must be at least 0"),
    (GAIN1 + "backlash = \"wide\"\n", "backlash must be a finite"),
    ("[plant]\nnum = [1.0]\nden = [10.0, 1.0]\ndelay = -1.0\n", "delay must be at least 0"),
    ("[plant]\nnum = [1.0]\ndelay = 1.0\n", "num and den go together"),
    ("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ngain = 2.0\ndelay = 1.0\n", "not both"),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[autotune]\nrelay_amplitude = 0\n",
        "[autotune] relay_amplitude must be greater than 0",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[autotune]\nsample_time = 0.1\n",
        "unknown key [autotune] sample_time",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[autotune]\nrule = 'magic'\n",
        "rule must be one of",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[autotune]\nprofile = 'fast'\n",
        "profile must be one of short, paper",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[autotune]\nrecord_fit = false\n",
        'profile = "short" needs record_fit = true',
    ),
    ("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n[tuning]\n", "unknown section [tuning]"),
    ("[plant]\nnum = 'x'\nden = [1.0, 1.0]\ndelay = 1.0\n", "num must be a list"),
    ("[plant\n", "not valid TOML"),
    ("[scan]\nsample_time = 0.01\n", "the [plant] section is required"),
    ("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\nseed = -3\n", "seed must be"),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\noperating_point = 500.0\n",
        "operating_point must lie inside",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\noperating_point = -5.0\n",
        "operating_point must lie inside",
    ),
    (
        "[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n"
        "[pid]\nout_min = 5.0\nout_max = 1.0\n",
        "out_max must be greater than",
    ),
]


def test_an_operating_point_below_zero_is_valid_within_output_limits_below_zero():
    # a split-range or bipolar output (-100..100 %): the limits bound the operating point
    cfg = parse_config("[plant]\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n"
                       "operating_point = -5.0\n[pid]\nout_min = -100.0\nout_max = 100.0\n")
    assert cfg.process.operating_point == -5.0


@pytest.mark.parametrize("text, message", BAD)
def test_bad_config_is_a_one_line_error(text, message):
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    text = str(info.value)
    assert message in text
    assert "\n" not in text


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")
