"""The experiment as a JSON-ready dict and as a readable text summary."""

from autotuner.result import Model
from scan_cycle.experiment import ExperimentResult
from scan_cycle.report.validation import summary_lines, validate


def _model_dict(m: Model | None) -> dict | None:
    return None if m is None else dict(m.__dict__)


def to_json_dict(x: ExperimentResult) -> dict:
    """The result in the documented JSON layout (times in s, frequencies in rad/s)."""
    r = x.result
    cfg = x.config
    h = cfg.scan.sample_time
    status = r.status
    error = r.error
    if status == "busy":
        status = "error"
        error = {
            "code": -1,
            "name": "simulation_too_short",
            "message": "the simulation ended before the test did; raise [scan] max_duration",
        }
    return {
        "status": status,
        "error": error,
        "warnings": r.warnings,
        "measurements": r.measurements,
        "model": _model_dict(r.model),
        "model_closed_form": _model_dict(r.model_closed_form),
        "model_refined": _model_dict(r.model_refined),
        "model_record_fit": _model_dict(r.model_record_fit),
        "record_fit_source": r.record_fit_source,
        "model_critical": r.model_critical,
        "model_used": r.model_used,
        "candidates_fit_percent": r.candidates,
        "theta_source": r.theta_source,
        "refine_iterations": r.refine_iterations,
        "pid": None if r.pid is None else dict(r.pid, tau_c=cfg.tuner.tau_c,
                                                ms_max=cfg.tuner.ms_max),
        "plant": {
            "transfer_function": cfg.plant.describe(),
            "num": list(cfg.plant.num),
            "den": list(cfg.plant.den),
            "delay": cfg.plant.delay,
        },
        "quality_index": x.quality,
        "validation": validate(x),
        "phases": r.phases,
        "experiment": {
            "sample_time": h,
            "scans": x.scans,
            "duration_s": x.scans * h,
            "wall_time_s": x.wall_time_s,
            "config": cfg.source,
            **r.test,
        },
    }


def _f(v, fmt=".6g") -> str:
    return "n/a" if v is None else format(v, fmt)


def _se(v) -> str:
    """' +- v' for a standard error from the noise, '' noise-free or without one."""
    return f" +- {v:.3g}" if v is not None and v > 0.0 else ""


def _model_line(name: str, m: Model | None, index: float | None) -> str:
    if m is None:
        return f"  {name:<14} n/a"
    if m.T1 is not None:
        shape = f"T1 {_f(m.T1)} s  T2 {_f(m.T2)} s"
    else:
        shape = f"T {_f(m.T)} s  xi {_f(m.xi, '.4f')} ({m.form})"
    idx = "" if index is None else f"  I {index:.3g}"
    return (
        f"  {name:<14} K {_f(m.K)}  theta {_f(m.theta)} s  {shape}  (a {_f(m.a)}, b {_f(m.b)}){idx}"
    )


def _sample_time_note(d: dict) -> str:
    """' = X s (this test: h s)' after the sample_time_too_coarse message."""
    rec = d["measurements"]["recommended_sample_time"]
    return f" = {_f(rec, '.3g')} s (this test: {d['experiment']['sample_time']:g} s)"


def _models_lines(x: ExperimentResult, d: dict) -> list[str]:
    """The models and the true plant ('Models: none' when the test handed back none)."""
    if d["theta_source"] is None:
        return ["Models: none (a test that ends in an error hands back no model)",
                f"  true plant     {d['plant']['transfer_function']}"]
    q = x.quality
    lines = [
        f"Models (closed form and refined: dead time from {d['theta_source']}; I of "
        "docs/method.md vs the true plant):",
        _model_line("closed form", x.result.model_closed_form, q.get("model_closed_form")),
        _model_line("refined", x.result.model_refined, q.get("model_refined")),
        _model_line("record fit", x.result.model_record_fit, q.get("model_record_fit")),
    ]
    if d["record_fit_source"] == "gain_model_step":
        lines.append("                 (the SOPDT fitted to the step of the gain model, K "
                     f"{_f(d['measurements']['K_gain_model'])}: the record shows more than the "
                     "SOPDT form)")
    c = d["model_critical"]
    ci = q.get("model_critical")
    lines.append(
        f"  {'crit. damped':<14} K {_f(c['K'])}  theta_c {_f(c['theta_c'])} s  "
        f"Tm {_f(c['Tm'])} s" + ("" if ci is None else f"  I {ci:.3g}")
    )
    lines.append(f"  true plant     {d['plant']['transfer_function']}")
    fits = ", ".join(f"{k} {_f(v, '.4f')} %" for k, v in d["candidates_fit_percent"].items()
                     if v is not None)
    lines.append(f"  tuned from     {d['model_used']} (fit on the block's record: {fits})")
    return lines


def _pid_lines(p: dict | None) -> list[str]:
    if p is None:
        return ["PID: none (the settings before the test were restored)"]
    lines = [f"PID ({p['rule']}, {p['form']}):",
             f"  Kp {_f(p['Kp'])}   Ti {_f(p['Ti'])} s   Td {_f(p['Td'])} s"
             f"   Ms on the model {_f(p['ms_model'], '.3g')}"]
    alt = p.get("alternative")
    if alt is not None:
        lines.append(f"  also held on the alternative model theta {_f(alt['theta'])} s, "
                     f"a {_f(alt['a'])} s^2, b {_f(alt['b'])} s (docs/method.md 7.6)")
    if p["detune"] is not None and p["detune"] > 1.0:
        met = p["ms_model"] is not None and p["ms_model"] <= p["ms_max"]
        lines.append(f"  detuned by {p['detune']:.4g} from the {p['rule']} settings: Ms on the "
                     f"model {'within' if met else 'still above, at the most detuning,'} "
                     f"ms_max {p['ms_max']:g}; |S| at the measured points at most "
                     f"{_f(p.get('ms_measured'), '.3g')}; loop gain above w1 at most "
                     f"{_f(p.get('band_gain'), '.3g')} (below 1: no crossover above it)")
    return lines


def summary(x: ExperimentResult, d: dict | None = None) -> str:
    """A readable multi-line summary of the experiment (d: its to_json_dict, if made)."""
    d = to_json_dict(x) if d is None else d
    m = d["measurements"]
    lines = [f"Autotune on {d['plant']['transfer_function']}  ({d['experiment']['config']})"]
    if d["status"] == "done":
        lines.append("Status: done")
    else:
        e = d["error"]
        note = _sample_time_note(d) if e["name"] == "sample_time_too_coarse" else ""
        lines.append(f"Status: ERROR {e['code']} {e['name']}: {e['message']}{note}")
        rec = m["recommended_pretest_timeout"]
        if e["name"] in ("no_steady_state", "drift") and rec is not None:
            lines.append(f"  recommended pretest_timeout: {_f(rec)} s")
    for w in d["warnings"]:
        note = _sample_time_note(d) if w["name"] == "sample_time_too_coarse" else ""
        lines.append(f"Warning {w['code']} {w['name']}: {w['message']}{note}")
        if w["name"] == "noise_high":
            lines.append(f"  recommended relay amplitude: "
                         f"{_f(d['measurements']['recommended_relay_amplitude'])}")
        if w["name"] == "pretest_unsettled":
            rec = d["measurements"]["recommended_pretest_timeout"]
            lines.append(f"  recommended pretest_timeout: {_f(rec)} s" if rec is not None else
                         "  the pretest's own limit ended it (200 response delays or 100 "
                         "windows, docs/method.md 2.2), not pretest_timeout")
    skipped = d["experiment"]["skipped_phases"]

    def saturation(n: int) -> str:
        if f"sat_relay{n}" in skipped:
            return f" saturation relay not run: w{n} {_f(m[f'omega{n}'])} rad/s from the relay"
        return (f" saturation relay: period {_f(m[f'period{n}'])} s"
                f"  w{n} {_f(m[f'omega{n}'])} rad/s")

    lines += [
        "Measurements:",
        f"  K {_f(m['K'])} (pretest {_f(m['K_pretest'])}{_se(m['K_pretest_se'])})"
        f"   dead time {_f(m['dead_time'])} s"
        f"   limit-cycle delay {_f(m['limit_cycle_delay'])} s   noise {_f(m['noise_std'])}",
        f"  relay 1: A {_f(m['amplitude1'])}  Ku1 {_f(m['Ku1'])}  "
        f"period {_f(m['period1_relay'])} s;" + saturation(1),
        f"  relay 2: A {_f(m['amplitude2'])}  Ku2 {_f(m['Ku2'])}  "
        f"period {_f(m['period2_relay'])} s;" + saturation(2),
    ]
    lines += _models_lines(x, d)
    lines += summary_lines(d["validation"])
    lines += _pid_lines(d["pid"])
    lines.append("Timeline:")
    for ph in d["phases"]:
        periods = ph["ultimate_periods"]
        tu = "" if periods is None else f"  ({periods:.2f} Tu)"
        lines.append(
            f"  {ph['phase']:<13} start {ph['start_s']:9.2f} s   duration {ph['duration_s']:8.2f} s"
            + tu
        )
    e = d["experiment"]
    if e["skipped_phases"]:
        why = ("the record fit of the step and the relay cycles explains the record to its"
               " noise floor" if "relay2" in e["skipped_phases"]
               else "the refinement and the record fit hold what they measure")
        lines.append(f"  ({e['profile']} profile: {', '.join(e['skipped_phases'])} not run:"
                     f" {why})")
    if e["ultimate_periods"] is not None:
        lines.append(
            f"Test {e['test_duration_s']:.2f} s = {e['ultimate_periods']:.2f} ultimate periods"
            f" (Tu {e['ultimate_period_s']:.4g} s, {e['profile']} profile); largest pv"
            f" excursion {_f(e['max_pv_excursion'], '.4g')},"
            f" in the pretest {_f(e['pretest_pv_excursion'], '.4g')}"
        )
    lines.append(
        f"Simulated {e['duration_s']:.2f} s in {e['scans']} scans of {e['sample_time']} s"
        f" ({e['wall_time_s']:.3f} s wall)"
    )
    return "\n".join(lines)
