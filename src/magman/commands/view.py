"""``magman view LOG`` and ``magman animate LOG``: look at a recording again."""

from __future__ import annotations

import argparse

from magman.cli import print_json


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``view`` and ``animate``."""
    from magman.cli import help_kwargs, nonnegative_int, positive_float

    v = sub.add_parser("view", help="play a recording in the browser (time slider, speed)",
                       description="Serve a recording made with --record on "
                       "http://127.0.0.1:PORT/ and play it there; Ctrl-C ends.",
                       **help_kwargs("magman view out/run.mcap --port 8080"))
    v.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    v.add_argument("--port", type=nonnegative_int, default=8080,
                   help="TCP port on 127.0.0.1 (default: 8080; 0: any free port)")
    v.add_argument("--duration", type=positive_float, metavar="S", default=None,
                   help="serve for S seconds, then exit (default: until Ctrl-C)")
    v.add_argument("--json", action="store_true", help="print one JSON object when it ends")
    v.set_defaults(func=_view)
    a = sub.add_parser("animate", help="write the top view and traces of a recording as "
                       "MP4 or GIF",
                       description="Draw the top view (coils coloured by activation, balls, "
                       "trails) and the x/y traces of a recording into a video.",
                       **help_kwargs("magman animate out/run.mcap --out out/run.mp4"))
    a.add_argument("log", metavar="LOG", help="a recording (.mcap) written by --record")
    a.add_argument("--out", default="out/run.mp4", metavar="FILE",
                   help="run.mp4 or run.gif (default: out/run.mp4)")
    a.add_argument("--fps", type=positive_float, default=25.0, help="frames per second (25)")
    a.add_argument("--speed", type=positive_float, default=1.0,
                   help="run seconds per second of video (1)")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=_animate)


def _view(args: argparse.Namespace) -> int:
    from magman.commands.recording import opened
    from magman.view.session import serve_recording

    log = opened(args.log)
    info = serve_recording(args.log, args.port, args.duration,
                           announce=None if args.json else print)
    if args.json:
        print_json({**info, "log_info": log})
    return 0


def _animate(args: argparse.Namespace) -> int:
    from magman.animation import SUFFIXES
    from magman.commands.recording import opened
    from magman.outputs import OutputLock, check_output_file
    from magman.view.session import animate_recording

    check_output_file(args.out, "--out", suffixes=SUFFIXES)  # before the log is read
    log = opened(args.log)
    with OutputLock(args.out, "--out"):
        info = animate_recording(args.log, args.out, fps=args.fps, speed=args.speed)
    if args.json:
        print_json({**info, "log_info": log})
    else:
        print(f"wrote {info['path']} ({info['frames']} frames)")
    return 0
