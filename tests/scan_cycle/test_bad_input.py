"""Input a command cannot use: binary or non-UTF-8 configs, sweep specs and result files, and
configs whose buffers would not fit, end with one line on stderr and exit status 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from scan_cycle import budget
from scan_cycle.cli import main
from scan_cycle.config import ConfigError, parse_config
from scan_cycle.retune import RetuneError, load_result
from scan_cycle.sweep.spec import SweepSpecError, parse_sweep_spec
from scan_cycle.textfile import MAX_INPUT_BYTES

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
BINARY = bytes(range(256)) * 4  # NUL bytes, and 0x80-0xff not valid UTF-8
LATIN_1 = "[plant]\n# Kühler\nnum = [1.0]\nden = [1.0, 1.0]\ndelay = 1.0\n".encode("latin-1")
PLANT = "[plant]\nnum = [2.0]\nden = [20.0, 12.0, 1.0]\n"
BUS = ["--interface", "virtual", "--channel", "bad-input-test"]


def _one_line_error(capsys, rc, *needles):
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("autotune: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err


@pytest.fixture(params=["binary", "latin-1"])
def unreadable(request, tmp_path):
    path = tmp_path / "input.toml"
    path.write_bytes(BINARY if request.param == "binary" else LATIN_1)
    return path


@pytest.mark.parametrize("command", [
    ["run"], ["run", "--stepped"], ["can", *BUS, "--emulate"], ["plant-emulator", *BUS],
])
def test_a_config_that_is_not_utf8_text(capsys, unreadable, command):
    rc = main([command[0], str(unreadable), *command[1:]])
    _one_line_error(capsys, rc, "cannot read config", "not UTF-8 text")


def test_a_sweep_spec_or_its_plant_config_that_is_not_utf8_text(capsys, tmp_path, unreadable):
    _one_line_error(capsys, main(["sweep", str(unreadable)]), "cannot read sweep spec",
                    "not UTF-8 text")
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[sweep]\nplants = ["{unreadable.name}"]\n')
    _one_line_error(capsys, main(["sweep", str(spec)]), "cannot read config", "not UTF-8")


def test_a_result_file_that_is_not_utf8_text(capsys, unreadable):
    _one_line_error(capsys, main(["tune", str(unreadable)]), "not UTF-8 text")


def test_console_script_binary_config_no_traceback(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(BINARY)
    p = subprocess.run([sys.executable, "-m", "scan_cycle.cli", "run", str(path)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.startswith("autotune: error: cannot read config")


def test_a_huge_or_nul_named_input_is_refused(capsys, tmp_path):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate(MAX_INPUT_BYTES + 1)
    _one_line_error(capsys, main(["run", str(big)]), "larger than 16 MiB")
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nplants = ["a\\u0000b.toml"]\n')
    _one_line_error(capsys, main(["sweep", str(spec)]), "NUL character")


@pytest.mark.parametrize("text, message", [
    ("[" * 100_000, "not valid JSON"),  # nested too deep for the decoder
    ('{"status": "done", "model": {"K": 1, "theta": 1, "a": 1, "b": 2}, "measurements": {},'
     ' "pid": 3}', "pid is not an object"),
    ('{"status": "done", "model": {"K": 1, "theta": 1, "a": 1, "b": 2}, "measurements": {},'
     ' "pid": {}, "experiment": {"sample_time": "fast"}}', "sample_time"),
    ('{"status": "done", "model": {"K": 1, "theta": 1, "a": 1, "b": 2}, "measurements": {},'
     ' "pid": {}, "experiment": [1]}', "sample_time"),
])
def test_result_files_that_decode_to_something_else(tmp_path, capsys, text, message):
    path = tmp_path / "r.json"
    path.write_text(text)
    with pytest.raises(RetuneError, match=message):
        load_result(path)
    _one_line_error(capsys, main(["tune", str(path)]), message)


# --- sizes ------------------------------------------------------------------------------------


def test_a_delay_not_below_max_duration_is_refused():
    with pytest.raises(ConfigError, match=r"\[plant\] delay \(1e\+06 s\) must be below "
                                          r"\[scan\] max_duration \(20000 s\)"):
        parse_config(PLANT + "delay = 1e6\n")
    parse_config(PLANT + "delay = 19999.0\n")


@pytest.mark.parametrize("text, key, what", [
    # dead time 1e6 s: a 1 GiB ring at h, the index I's response at 6e-4 s 16 GiB
    ("[scan]\nmax_duration = 2e6\n" + PLANT + "delay = 1e6\n", "[plant] delay", "index I"),
    ("[scan]\nmax_duration = 1e9\n" + PLANT + "delay = 3.0\n", "[scan] max_duration", "trace"),
    # a fast plant (lag sum 2 ms): the index I's response at 1e-7 s over a 1000 s dead time
    ("[plant]\nnum = [1.0]\nden = [1e-6, 0.002, 1.0]\ndelay = 1000.0\n", "[plant] delay",
     "index I"),
])
def test_a_config_whose_buffers_exceed_1_gib_is_refused_naming_the_key(text, key, what):
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    message = str(info.value)
    assert message.endswith(f"lower {key}") and what in message and "\n" not in message


def test_the_paper_configs_fit_with_their_figures():
    from scan_cycle.config import load_config

    for path in sorted(CONFIGS.glob("plant*.toml")):
        cfg = load_config(path)
        assert budget.over_budget(cfg.scan, cfg.plant, figures=True) is None, path


def test_the_run_command_refuses_before_running(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr("scan_cycle.experiment.run_experiment", _not_reached)
    path = tmp_path / "big.toml"
    path.write_text(PLANT + "delay = 1e6\n")
    _one_line_error(capsys, main(["run", str(path)]), "must be below [scan] max_duration")


def _not_reached(*args, **kwargs):
    raise AssertionError("the run started")


def test_sweep_variants_and_counts_are_checked(tmp_path):
    with pytest.raises(SweepSpecError, match=r"delay x10000\): \[plant\] delay"):
        parse_sweep_spec('[sweep]\nplants = ["plant1.toml"]\n[grid]\ndelay = [1.0, 1e4]\n',
                         "s.toml", CONFIGS)
    with pytest.raises(SweepSpecError, match=r"1000000000 experiments .* lower \[sweep\] seeds"):
        parse_sweep_spec('[sweep]\nplants = ["plant1.toml"]\nseeds = 1000000000\n',
                         "s.toml", CONFIGS)
    with pytest.raises(SweepSpecError, match="200000 experiments"):
        parse_sweep_spec('[sweep]\nplants = ["plant1.toml"]\nseeds = 100000\n'
                         'noise_std = [0.001, 0.002]\n', "s.toml", CONFIGS)
    spec = parse_sweep_spec('[sweep]\nplants = ["plant1.toml"]\nseeds = 3\n'
                            'noise_std = [0.0, 0.002]\n[grid]\ngain = [1.0, 2.0]\n',
                            "s.toml", CONFIGS)
    assert spec.count() == len(spec.tasks()) == 2 * (1 + 3)


def test_json_of_a_result_file_still_loads(tmp_path):
    path = tmp_path / "r.json"
    path.write_text(json.dumps({"status": "done", "model": {"K": 1, "theta": 1, "a": 1, "b": 2},
                                "measurements": {}, "pid": {}, "experiment": None}))
    assert load_result(path)["pid"] == {}


BASE = CONFIGS / "plant1.toml"


@pytest.mark.parametrize("extra, message", [
    ("min_cycles = nan", "min_cycles must be finite, got nan"),
    ("max_cycles = inf", "max_cycles must be finite, got inf"),
    ("max_cycles = 100000000000000000000", "max_cycles must be at most 9007199254740992"),
    ("min_cycles = 1e300", "min_cycles must be at most"),
])
def test_a_whole_number_setting_that_is_not_finite_or_too_large(capsys, tmp_path, extra,
                                                                 message):
    path = tmp_path / "c.toml"
    path.write_text(BASE.read_text() + extra + "\n")
    _one_line_error(capsys, main(["run", str(path)]), message)


def test_a_time_constant_the_sample_time_cannot_resolve(capsys, tmp_path):
    # 1e300 s at h = 0.01 s: the sampled pole is 1 to double precision, no steady state
    path = tmp_path / "c.toml"
    path.write_text("[scan]\nsample_time = 0.01\n[plant]\nnum = [2.0]\nden = [1e300, 1.0]\n"
                    "delay = 1.0\n")
    _one_line_error(capsys, main(["run", str(path)]), "a time constant of 1e+300 s",
                    "no steady state")


def test_times_past_max_duration_are_never_reached_and_overflow_nothing():
    from scan_cycle.experiment import _setup

    cfg = parse_config("[scan]\npost_time = 1e308\n" + PLANT + "delay = 3.0\n"
                       "load_step = 1.0\nload_time = 1e308\n")
    _, max_scans, _, _, _, post_scans, load_scan = _setup(cfg)
    assert post_scans == load_scan == max_scans == round(cfg.scan.max_duration / 0.01)


@pytest.mark.parametrize("grid, message", [
    ("delay = 1e9", "must be below [scan] max_duration"),
    ("time_constants = 1e300", "no steady state"),
    ("gain = 1e308", "non-finite coefficient"),
])
def test_a_family_sweep_scaled_out_of_range_is_refused_before_it_runs(grid, message):
    spec = f'[sweep]\nfamily = 1\nfamilies = ["fopdt"]\n[grid]\n{grid}\n'
    with pytest.raises(SweepSpecError, match=message.replace("[", r"\[")):
        parse_sweep_spec(spec)


def test_a_utf8_config_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.read_bytes())
    from scan_cycle.config import load_config

    assert load_config(path).plant == load_config(BASE).plant


@pytest.mark.parametrize("change, message", [
    (("model", "a", 1e308), "cannot be analysed numerically"),
    (("model", "theta", 1e7), "too far apart"),
    (("experiment", "sample_time", 1e-300), "too far apart"),
    (("pid", "tau_c", -1.0), "the result's pid.tau_c must be"),
])
def test_a_hand_edited_result_far_out_of_range_is_refused_in_one_line(capsys, tmp_path,
                                                                     change, message):
    good = tmp_path / "good.json"
    assert main(["run", "--json", str(good)]) == 0
    capsys.readouterr()
    d = json.loads(good.read_text())
    section, key, value = change
    d[section][key] = value
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    _one_line_error(capsys, main(["tune", str(bad)]), message)
