"""Command line: ``autotune run [CONFIG] [--json PATH] [--trace PATH]``,
``autotune tune RESULT.json [--rule RULE] [--tau-c X]``, ``autotune precompile [CONFIG]``
and the can, plant-emulator and sweep commands."""

import argparse
import json
import math
import os
import sys

from scan_cycle.atomic import atomic_open, check_distinct_outputs, check_output_path
from scan_cycle.config import ConfigError, check_size, load_config

# The exceptions that are a user's mistake (one line, exit code 2), by module. A command
# imports only what it uses, so only the modules already loaded are checked.
USER_ERRORS = {
    "scan_cycle.config": "ConfigError",
    "scan_cycle.atomic": "OutputPathError",
    "autotuner.settings": "SettingsError",
    "plant_sim.model": "PlantError",
    "scan_cycle.retune": "RetuneError",
    "scan_cycle.report.plots": "PlotError",
    "scan_cycle.can.cli": "BusError",
    "scan_cycle.can.frames": "CanUnavailable",
    "scan_cycle.opcua.adapter": "OpcUaError",
}


def _is_user_error(exc: Exception) -> bool:
    return any(
        isinstance(exc, getattr(sys.modules[module], name))
        for module, name in USER_ERRORS.items()
        if module in sys.modules
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="autotune", description="Relay SOPDT PID autotuner")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulated autotune (default: paper plant 1, h = 0.01 s)")
    run.add_argument("config", nargs="?", help="TOML config (see configs/)")
    run.add_argument("--json", metavar="PATH", help="write the result as JSON")
    run.add_argument("--trace", metavar="PATH", help="write the trace as CSV")
    run.add_argument(
        "--report", metavar="PATH",
        help="write a Markdown report with the figures next to it (needs the plot extra)",
    )
    run.add_argument(
        "--plot", metavar="DIR", help="write PNG figures to DIR (needs the plot extra)"
    )
    run.add_argument(
        "--stepped",
        action="store_true",
        help="run the Python loop, one jitted scan per tick (same result, slower)",
    )
    tune = sub.add_parser(
        "tune", help="retune from a saved result (autotune run --json) without retesting"
    )
    tune.add_argument("result", help="result JSON written by 'autotune run --json'")
    tune.add_argument("--rule", help="simc, zn, imc or amigo (default: the rule of the run)")
    tune.add_argument(
        "--tau-c", type=float, default=None, metavar="X",
        help="closed-loop time constant [s] for simc/imc (default: the run's; 0 = theta)",
    )
    tune.add_argument("--json", metavar="PATH", help="write the settings and robustness as JSON")
    from scan_cycle.can.cli import add_bus_arguments

    bus = sub.add_parser("can", help="autotune over a CAN bus against a plant emulator (lockstep)")
    add_bus_arguments(bus)
    bus.add_argument("--json", metavar="PATH", help="write the result as JSON")
    bus.add_argument("--trace", metavar="PATH", help="write the trace as CSV")
    bus.add_argument("--log", metavar="PATH", help="record the bus (.asc or .blf)")
    bus.add_argument("--emulate", action="store_true",
                     help="run the plant emulator in this process (e.g. on a virtual bus)")
    bus.add_argument("--realtime", action="store_true",
                     help="scan at the sample time on the monotonic clock (default: lockstep)")
    bus.add_argument("--plot", metavar="DIR", help="write PNG figures to DIR (plot extra)")
    bus.add_argument("--wait", type=float, default=None, metavar="S",
                     help="longest wait for the plant's first frame [s] (default 120)")
    bus.add_argument("--timeout", type=float, default=1.0, metavar="S",
                     help="lockstep: longest wait for each scan's measurement [s] (default 1)")
    ua = sub.add_parser("opcua", help="autotune through an OPC UA server (lockstep or real "
                                      "time)")
    ua.add_argument("config", nargs="?", help="TOML config (see configs/), [opcua] section")
    ua.add_argument("--endpoint", metavar="URL",
                    help="server URL (default: [opcua] endpoint, opc.tcp://127.0.0.1:4840)")
    for name in ("pv", "cv", "sp"):
        ua.add_argument(f"--{name}", metavar="NODE", help=f"node id of {name} (default: "
                        f"[opcua] {name})")
    ua.add_argument("--json", metavar="PATH", help="write the result as JSON")
    ua.add_argument("--trace", metavar="PATH", help="write the trace as CSV")
    ua.add_argument("--plot", metavar="DIR", help="write PNG figures to DIR (plot extra)")
    clock = ua.add_mutually_exclusive_group()
    clock.add_argument("--realtime", action="store_true",
                       help="scan at the sample time on the monotonic clock")
    clock.add_argument("--lockstep", action="store_true",
                       help="one scan per plant step, counted on the step node (default)")
    ua.add_argument("--wait", type=float, default=None, metavar="S",
                    help="longest wait for the server to answer [s] (default 120)")
    emu = sub.add_parser("plant-emulator",
                         help="serve the configured plant on a CAN bus or as an OPC UA server")
    add_bus_arguments(emu)
    emu.add_argument("--opcua-server", nargs="?", const="", metavar="URL",
                     help="serve as an OPC UA server at URL instead (default: [opcua] "
                          "endpoint, opc.tcp://127.0.0.1:4840)")
    emu_clock = emu.add_mutually_exclusive_group()
    emu_clock.add_argument("--realtime", action="store_true",
                           help="free-running at the sample time (default: lockstep)")
    emu_clock.add_argument("--lockstep", action="store_true",
                           help="one plant step per u frame or cv write (default)")
    emu.add_argument("--drop-rate", type=float, default=0.0, metavar="P",
                     help="fault: share of the y frames not sent, at random, in [0, 1)")
    emu.add_argument("--latency", type=float, default=0.0, metavar="S",
                     help="fault: extra delay before each y frame [s]")
    emu.add_argument("--freeze-after", type=int, metavar="STEPS",
                     help="fault: y stays at its value from plant step STEPS on")
    emu.add_argument("--stop-after", type=int, metavar="STEPS",
                     help="fault: stop serving after STEPS plant steps (OPC UA: the server "
                          "shuts down)")
    emu.add_argument("--bad-status-after", type=int, metavar="STEPS",
                     help="fault, OPC UA: pv's status Bad from plant step STEPS on")
    emu.add_argument("--wrong-type-after", type=int, metavar="STEPS",
                     help="fault, OPC UA: pv a String from plant step STEPS on")
    emu.add_argument("--timeout", type=float, default=20.0, metavar="S",
                     help="lockstep: longest wait for the controller's next frame [s] "
                          "(default 20)")
    pre = sub.add_parser(
        "precompile", help="compile the kernels into numba's cache, so the first run starts warm"
    )
    pre.add_argument("config", nargs="?", help="TOML config whose plant to compile for "
                     "(default: paper plant 1)")
    sweep = sub.add_parser("sweep", help="many simulated experiments in parallel, one table")
    sweep.add_argument("spec", help="sweep spec TOML: plants, grid, noise levels, seeds")
    sweep.add_argument("--workers", type=int, metavar="N", help="processes (default: all cores)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler, e.g. tcp://host:8786 "
                            "(needs the cluster extra)")
    sweep.add_argument("--csv", metavar="PATH", help="write one row per experiment as CSV")
    sweep.add_argument("--json", metavar="PATH", help="write the rows and the summary as JSON")
    sweep.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return p


def _can(args) -> int:
    from scan_cycle.can.adapter import FIRST_FRAME_S
    from scan_cycle.can.cli import run_can
    from scan_cycle.report.result import summary, to_json_dict

    cfg = load_config(args.config)
    _check_outputs(args, cfg)
    if args.log:
        check_output_path(args.log, option="--log")
    _require_plotting(args)
    wait_s = FIRST_FRAME_S if args.wait is None else args.wait
    if not (wait_s > 0.0 and args.timeout > 0.0):
        raise ConfigError("--wait and --timeout must be > 0")
    timing = None
    if args.realtime:
        from scan_cycle.can.cli import CONTROLLER_RECEIVES, open_bus, run_realtime_session

        bus = open_bus(args.interface, args.channel, CONTROLLER_RECEIVES)
        try:
            x, timing, c = run_realtime_session(cfg, bus, wait_s=wait_s)
        finally:
            bus.shutdown()
    else:
        x, io = run_can(cfg, args.interface, args.channel, args.log, args.emulate, wait_s,
                        args.timeout)
        c = io.counters
    d = to_json_dict(x)
    print(summary(x, d))
    print(f"Bus: {c.received} frames received, {c.sent} sent, {c.unknown_id} unknown ids, "
          f"{c.bad_frame} bad frames, {c.bad_crc} bad CRCs, {c.alive_repeated} repeated, "
          f"{c.alive_skipped} skipped and {c.alive_wrong} wrong alive counters, "
          f"{c.stale_scans} stale scans")
    d["bus"] = dict(c.__dict__)
    return _finish_session(args, x, d, timing, c.fault)


def _finish_session(args, x, d: dict, timing, fault: str | None) -> int:
    """The end of a session over a process I/O (CAN, OPC UA): the real-time timing, the
    outputs, the I/O fault on stderr; the exit status."""
    if timing is not None:
        d["timing"] = timing.to_dict()
        print(f"Timing: lateness p50 {1e3 * timing.lateness_p50:.3f} ms, p99 "
              f"{1e3 * timing.lateness_p99:.3f} ms, max {1e3 * timing.lateness_max:.3f} ms, "
              f"{timing.overruns} overruns")
    _write_outputs(args, x, d)
    if fault:
        print(f"autotune: error: {fault}", file=sys.stderr)
        return 1
    return 0 if d["status"] == "done" else 1


def _require_plotting(args) -> None:
    """Fail before the test when figures are asked for and matplotlib is missing."""
    if getattr(args, "plot", None) or getattr(args, "report", None):
        from scan_cycle.report.plots import pyplot

        pyplot()


def _check_outputs(args, cfg=None) -> None:
    """Fail before the run when an output path cannot be written, or (given the config) when
    the figures asked for would need more than the memory allowed (scan_cycle.budget)."""
    files = {f"--{option}": getattr(args, option, None) for option in ("json", "trace", "report")}
    for option, path in files.items():
        if path is not None:
            check_output_path(path, option=option)
    check_distinct_outputs(files)
    plot, report = getattr(args, "plot", None), getattr(args, "report", None)
    if plot is not None:
        check_output_path(plot, directory=True, option="--plot")
    if report:
        from scan_cycle.report.markdown import default_figure_dir

        check_output_path(default_figure_dir(report), directory=True, option="--report")
    if cfg is not None and (plot or report):
        check_size(cfg.scan, cfg.plant, figures=True)


def _write_outputs(args, x, d: dict) -> None:
    """The files a run or can command was asked for: JSON, trace CSV, figures, report (each
    whole or not at all: scan_cycle.atomic)."""
    if args.json:
        with atomic_open(args.json, "w", encoding="utf-8") as f:
            json.dump(d, f, indent=2)
    if args.trace:
        x.trace.to_csv(args.trace)
    if args.plot:
        from scan_cycle.report.plots import write_plots

        for path in write_plots(x, args.plot):
            print(f"wrote {path}")
    if getattr(args, "report", None):
        from scan_cycle.report.markdown import write_report

        print(f"wrote {write_report(x, args.report)}")


def _opcua(args) -> int:
    from scan_cycle.opcua.cli import FIRST_ANSWER_S, run_opcua, settings_of
    from scan_cycle.report.result import summary, to_json_dict

    cfg = load_config(args.config)
    settings = settings_of(cfg, args.endpoint, pv=args.pv, cv=args.cv, sp=args.sp)
    _check_outputs(args, cfg)
    _require_plotting(args)
    wait_s = FIRST_ANSWER_S if args.wait is None else args.wait
    if not wait_s > 0.0:
        raise ConfigError("--wait must be > 0")
    x, io, timing = run_opcua(cfg, settings, args.realtime, wait_s)
    c = io.counters
    d = to_json_dict(x)
    print(summary(x, d))
    print(f"OPC UA: {c.reads} reads, {c.writes} cv writes, {c.stale_scans} stale scans "
          f"({c.late_steps} late steps, {c.bad_status} bad status)")
    d["opcua"] = {"endpoint": settings.endpoint, "security_policy": settings.security_policy,
                  "security_mode": settings.security_mode, "user": settings.user or None,
                  "clock": "realtime" if args.realtime else "lockstep", **c.__dict__}
    return _finish_session(args, x, d, timing, c.fault)


def _opcua_emulator(args) -> int:
    from scan_cycle.opcua.cli import run_plant_server, settings_of

    cfg = load_config(args.config)
    settings = settings_of(cfg, args.opcua_server or None)
    em = run_plant_server(cfg, settings, realtime=args.realtime, timeout_s=args.timeout,
                          bad_status_after=args.bad_status_after,
                          wrong_type_after=args.wrong_type_after, drop_rate=args.drop_rate,
                          latency_s=args.latency, freeze_after=args.freeze_after,
                          stop_after=args.stop_after)
    if em.fault:
        print(f"autotune: error: plant emulator: {em.fault}", file=sys.stderr)
        return 2
    print(f"plant emulator: {em.k} steps served at {em.endpoint}; {em.writes} cv writes, "
          f"ended by {em.ended}")
    if em.ended == "timeout":
        what = "no controller answered" if em.writes == 0 else "no cv write"
        print(f"autotune: error: plant emulator: {what} for {args.timeout:g} s after "
              f"{em.k} steps", file=sys.stderr)
        return 2 if em.writes == 0 else 1
    return 1 if em.ended == "stop" else 0


def _emulator(args) -> int:
    from scan_cycle.can.cli import run_emulator

    if not 0.0 <= args.drop_rate < 1.0 or args.latency < 0.0 or not args.timeout > 0.0:
        raise ConfigError("--drop-rate must be in [0, 1), --latency >= 0 and --timeout > 0")
    if args.opcua_server is not None:
        return _opcua_emulator(args)
    if args.bad_status_after is not None or args.wrong_type_after is not None:
        raise ConfigError("--bad-status-after and --wrong-type-after need --opcua-server")
    em = run_emulator(load_config(args.config), args.interface, args.channel,
                      timeout_s=args.timeout, realtime=args.realtime,
                      drop_rate=args.drop_rate, latency_s=args.latency,
                      freeze_after=args.freeze_after, stop_after=args.stop_after)
    c = em.counters
    print(f"plant emulator: {em.k} steps served; {c.received} frames received, "
          f"{c.unknown_id} unknown ids, {c.bad_frame} bad frames, {c.bad_crc} bad CRCs, "
          f"{c.alive_repeated} repeated, {c.alive_skipped} skipped and {c.alive_wrong} wrong "
          f"alive counters")
    if c.fault:
        print(f"autotune: error: plant emulator: {c.fault}", file=sys.stderr)
        return 1
    if em.ended == "timeout":
        print(f"autotune: error: plant emulator: no controller frame for {args.timeout:g} s "
              f"after {em.k} steps", file=sys.stderr)
        return 1
    return 0


def _tune(args) -> int:
    from scan_cycle.retune import format_retune, load_result, retune

    _check_outputs(args)
    d = load_result(args.result)
    rule = args.rule if args.rule is not None else d["pid"].get("rule", "simc")
    r = retune(d, rule, args.tau_c)
    print(format_retune(r))
    if args.json:
        with atomic_open(args.json, "w", encoding="utf-8") as f:
            json.dump({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                       for k, v in r.items()}, f, indent=2)
    return 0 if r["stable"] else 1


def _run(args) -> int:
    from scan_cycle.experiment import run_experiment
    from scan_cycle.report.result import summary, to_json_dict

    cfg = load_config(args.config)
    _check_outputs(args, cfg)
    _require_plotting(args)
    if not args.stepped:
        from scan_cycle.precompile import compile_for_cold_start

        compile_for_cold_start()
    x = run_experiment(cfg, stepped=args.stepped)
    d = to_json_dict(x)
    print(summary(x, d))
    _write_outputs(args, x, d)
    return 0 if d["status"] == "done" else 1


def _precompile(args) -> int:
    from scan_cycle.precompile import cache_dir, precompile

    cfg = load_config(args.config)
    seconds = precompile(cfg)
    print(f"autotune: kernels ready in {seconds:.1f} s (numba cache: {cache_dir()})")
    return 0


def _command(args) -> int:
    if args.command == "run":
        return _run(args)
    if args.command == "precompile":
        return _precompile(args)
    if args.command == "tune":
        return _tune(args)
    if args.command == "can":
        return _can(args)
    if args.command == "opcua":
        return _opcua(args)
    if args.command == "plant-emulator":
        return _emulator(args)
    if args.command == "sweep":
        from scan_cycle.sweep.engine import sweep_command

        return sweep_command(args)
    return 2


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    args = _parser().parse_args(argv)
    try:
        # small matrices (the kernels' records, the figures' step responses by expm): extra
        # BLAS threads only spin, ten times slower on busy cores
        with threadpool_limits(1, user_api="blas"):
            rc = _command(args)
        sys.stdout.flush()  # a reader that left shows here, not as a message at exit
        return rc
    except BrokenPipeError:  # the reader of stdout left (`| head`): stop without a message
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:  # Ctrl-C: no output is left half-written (scan_cycle.atomic)
        print("autotune: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"autotune: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"autotune: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
