"""``magman twin serve`` and ``magman run``: the hardware-in-the-loop bench and the runtime."""

from __future__ import annotations

import argparse
import sys

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``twin serve`` and ``run``."""
    from magman.cli import help_kwargs, nonnegative_int, positive_float
    from magman.protocol import WATCHDOG_S

    t = sub.add_parser("twin", help="the digital twin as hardware (coil modules + camera)",
                       description="The digital twin as hardware: magman twin serve.",
                       **help_kwargs("magman twin serve natural_oscillation --port 7700"))
    tsub = t.add_subparsers(dest="twin_command", metavar="SUBCOMMAND", required=True)
    s = tsub.add_parser(
        "serve", help="serve the twin on UDP+TCP PORT in wall-clock time",
        description="Serve the plant of SCENARIO as the coil modules (UDP PORT, the wire "
        "protocol of docs/protocol.md, 50 ms watchdog) and the camera (TCP PORT, "
        "positions or rendered frames at the camera rate with the real latency); on exit "
        "(duration, SIGTERM, SIGINT) it reports its counters.",
        **help_kwargs("magman twin serve natural_oscillation --port 7700 --duration 70 --json"))
    _scenario_arg(s)
    s.add_argument("--port", type=int, required=True, help="UDP and TCP port (1..65535)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    s.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds (default: at SIGTERM/SIGINT)")
    s.add_argument("--camera", choices=("positions", "frames"), default="positions",
                   help="what the camera sends (default: positions)")
    s.add_argument("--model", choices=("simplified", "rolling"), help="override the plant model")
    s.add_argument("--seed", type=nonnegative_int,
                   help="camera noise seed (default: the scenario's)")
    s.add_argument("--modules", type=nonnegative_int, default=1, metavar="M",
                   help="serve M coil modules on the one port (ids 0..M-1, the coils in M "
                   "consecutive blocks; drive them with --driver twin://HOST:PORT?modules=M)")
    s.add_argument("--view", type=nonnegative_int, metavar="PORT", default=None,
                   help="serve a live view of the plant on http://127.0.0.1:PORT/ (its all-off "
                   "button is the device's emergency stop)")
    s.add_argument("--json", action="store_true", help="print the report as JSON on exit")
    s.set_defaults(func=_twin_serve)

    r = sub.add_parser(
        "run", help="run the control step in real time against a source and a driver",
        description="Run SCENARIO's control step at the control rate on absolute "
        "deadlines, reading measurements from --source and commanding --driver; "
        "all coils off on exit, Ctrl-C, SIGTERM or any error. Exit codes: 0 done; "
        f"1 a watchdog overrun: a tick's step took longer than the device's watchdog "
        f"({1e3 * WATCHDOG_S:g} ms) while a coil was on (the report's watchdog_overruns, "
        "event and event_time_s); 2 bad input; 130 interrupted.",
        **help_kwargs("magman run natural_oscillation --twin 127.0.0.1:7700 --duration 60 "
                      "--json"))
    _scenario_arg(r)
    r.add_argument("--source", metavar="URL", help="measurement source (twin://, camera://, "
                   "video://, folder://, gst://, genicam://, raspi-ballpos-shm://, "
                   "raspi-ballpos-http://)")
    r.add_argument("--driver", metavar="URL",
                   help="coil driver (twin://, udp://, serial://, null://)")
    r.add_argument("--twin", metavar="HOST:PORT",
                   help="shorthand for --source twin://HOST:PORT --driver twin://HOST:PORT")
    r.add_argument("--duration", type=positive_float, metavar="S",
                   help="stop after S seconds (default: at Ctrl-C/SIGTERM)")
    r.add_argument("--record", metavar="LOG",
                   help="record the run into LOG (.mcap; an .npz export beside it)")
    r.add_argument("--no-realtime", action="store_true",
                   help="do not ask for SCHED_FIFO, lock the memory or freeze the GC")
    r.add_argument("--view", type=nonnegative_int, metavar="PORT", default=None,
                   help="serve a live view on http://127.0.0.1:PORT/ (stop, all coils off)")
    r.add_argument("--json", action="store_true", help="print the report as JSON")
    r.set_defaults(func=_run)


def _scenario_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="natural_oscillation",
                   help="shipped scenario name or TOML file (default: natural_oscillation)")


def _load(name: str):  # noqa: ANN202 - returns a Scenario
    from pathlib import Path

    from magman.scenario import builtin_scenario, load_scenario

    if name.endswith(".toml") or Path(name).is_file():
        return load_scenario(name)
    return builtin_scenario(name)


def _twin_serve(args: argparse.Namespace) -> int:
    from magman.twin import Twin, TwinConfig

    sc = _load(args.scenario)
    if args.model:
        sc = sc.replace(model=args.model)
    cfg = TwinConfig(host=args.host, port=args.port, camera=args.camera,
                     duration_s=args.duration,
                     seed=sc.seed if args.seed is None else args.seed,
                     modules=args.modules)
    twin = Twin(sc, cfg)
    if args.view is not None:
        try:
            from magman.view.live import LiveView

            view = LiveView(twin.scenario, args.view, "twin", pace=False)
            twin.attach_view(view, announce=lambda url: print(
                f"live view on {url}", file=sys.stderr, flush=True))
        except BaseException:
            twin.close()
            raise

    def ready() -> None:
        print(f"magman twin: serving {sc.name} ({sc.model} model, camera {cfg.camera}) on "
              f"udp+tcp {cfg.host}:{cfg.port}", file=sys.stderr, flush=True)

    report = twin.serve(ready)
    if args.json:
        print_json(report)
    else:
        for k in ("commands_received", "command_seq_gaps", "watchdog_trips",
                  "max_command_silence_to_all_off_s", "frames_published"):
            print(f"{k:<34} {report.get(k)}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from magman.runtime import run_session

    src, drv = args.source, args.driver
    if args.twin:
        if src or drv:
            raise ValueError("--twin replaces --source and --driver; give one or the other")
        src = drv = f"twin://{args.twin}"
        from urllib.parse import urlsplit

        try:
            port = urlsplit(src).port
        except ValueError as exc:
            raise ValueError(f"--twin {args.twin!r} is not HOST:PORT ({exc}); an IPv6 host "
                             "goes in brackets: [::1]:7700") from None
        if port is None:
            raise ValueError(f"--twin {args.twin!r} is not HOST:PORT (no port)")
    if not src or not drv:
        raise ValueError("magman run needs --source URL and --driver URL (or --twin HOST:PORT)")
    import contextlib

    sc = _load(args.scenario)
    factory = None
    held = contextlib.ExitStack()
    if args.record:
        from magman.outputs import OutputLock, check_output_file
        from magman.recording import Recorder

        check_output_file(args.record, "--record", suffixes=(".mcap",))
        held.enter_context(OutputLock(args.record, "--record"))  # a second writer: exit 2 now

        def factory():  # noqa: ANN202 - opened once the devices answer: bad input writes nothing
            return Recorder(args.record, sc, origin="run", on_full="drop")
    def ready() -> None:
        print(f"magman run: {sc.name} at {sc.platform.rates.control_rate_hz:g} Hz, "
              f"source {src}, driver {drv} (Ctrl-C stops, coils off)", file=sys.stderr,
              flush=True)

    def open_view():  # noqa: ANN202 - opened once the devices answer and the step is warm
        from magman.view.live import LiveView

        return LiveView(sc, args.view, "run", pace=False)

    with held:
        report = run_session(sc, src, drv, args.duration, realtime=not args.no_realtime,
                             recorder=factory, ready=ready,
                             open_view=None if args.view is None else open_view,
                             announce=lambda url: print(f"live view on {url}",
                                                        file=sys.stderr, flush=True))
    if args.json:
        print_json(report)
    else:
        for k in ("ticks", "deadline_miss_frac", "step_latency_p50_s", "step_latency_p99_s",
                  "first_300_ticks_max_step_latency_s", "watchdog_overruns",
                  "frame_age_mean_s", "frame_age_p99_s", "frames_lost", "commands_sent",
                  "ack_rtt_p99_s", "time_to_steady_s", "y_rms_m", "sched_fifo_granted",
                  "memory_locked", "stopped_by"):
            v = report.get(k)
            print(f"{k:<34} {v:.4g}" if isinstance(v, float) else f"{k:<34} {v}")
    from magman.cli import EXIT_EVENT

    fault = (report.get("driver_stats") or {}).get("fault")
    if fault:  # a hardware fault ended the run (the coils are off): not bad input, exit 1
        print(f"magman: driver fault: {fault}", file=sys.stderr)
        return EXIT_EVENT
    n = report.get("watchdog_overruns") or 0
    if n:
        print(f"magman run: {n} tick(s) took longer than the device's watchdog "
              f"({1e3 * report['watchdog_s']:g} ms) while a coil was on, the first at "
              f"{report['event_time_s']:.3f} s, the longest "
              f"{1e3 * report['watchdog_overrun_max_latency_s']:.1f} ms: a real module "
              "switched its coils off meanwhile", file=sys.stderr)
        return EXIT_EVENT
    return 0
