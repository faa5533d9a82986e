"""``karma-viz``: watch a running world over Zenoh in Rerun, live or into an .rrd file."""

from __future__ import annotations

import logging
import queue
import signal
import sys
import time

from cli.options import OneLineParser, add_viewer_arguments, add_zenoh_arguments
from protocol.transport import zenoh_config

log = logging.getLogger(__name__)


def import_viz():
    """The viz package, or a clear SystemExit saying how to install it."""
    try:
        import rerun  # noqa: F401

        from viz import sink
    except ImportError:
        sys.stderr.write("karma: the Rerun viewer is not installed; install the viz extra: "
                         "pip install 'karma-dmapf[viz]'  (or: python3 dev.py sim, which does)\n")
        raise SystemExit(2) from None
    return sink


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-viz``."""
    p = OneLineParser(prog="karma-viz", description="Subscribe to a world's keys and log them to Rerun.")
    add_viewer_arguments(p)
    p.add_argument("--timeout", type=float, default=0.0, help="stop after this many seconds (0: at the run's end)")
    add_zenoh_arguments(p)
    args = p.parse_args(argv)
    if not (args.record or args.spawn or args.serve or args.connect_viewer):
        p.error("say where the view goes: --record FILE.rrd, --spawn, --serve or --connect-viewer URL")
    try:
        zconf = zenoh_config(args)
    except ValueError as exc:
        p.error(str(exc))
    sink_mod = import_viz()
    from protocol import keys
    from protocol import messages as m
    from protocol.codec import ProtocolError, decode, decode_record, decode_records
    from protocol.transport import Link

    def stop(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    link = Link(args.world, -2, zconf)
    link.subscribe(keys.everyone(args.world))
    link.subscribe(keys.events(args.world))
    rec = sink_mod.open_recording(f"{args.world}", record=args.record, spawn=args.spawn, serve=args.serve,
                                  connect=args.connect_viewer)
    sink = sink_mod.RerunSink(rec, batch=bool(args.record))
    started, pending, logged = False, [], set()
    last_tick, ticks, ended = 0, None, None

    def log_records(records) -> None:
        # in tick order, each tick once: live records and the history may overlap
        for r in sorted(records, key=lambda r: r.tick):
            if r.tick in logged:
                continue
            if r.tick > (max(logged) if logged else 0) + 1:
                fill_gap(r.tick)  # a record went by before this viewer was subscribed
            logged.add(r.tick)
            sink.on_record(r)

    def fill_gap(upto: int) -> None:
        for data in link.fetch(keys.history(args.world), timeout=1.0):
            try:
                past = decode_records(data)
            except ProtocolError as exc:
                log.warning("ignored the history: %s", exc)
                continue
            for r in sorted(past, key=lambda r: r.tick):
                if r.tick < upto and r.tick not in logged:
                    logged.add(r.tick)
                    sink.on_record(r)

    def catch_up() -> None:
        past = []
        for data in link.fetch(keys.history(args.world), timeout=1.0):
            try:
                past.extend(decode_records(data))
            except ProtocolError as exc:
                log.warning("ignored the history: %s", exc)
        log_records(past + pending)
        pending.clear()
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        while deadline is None or time.monotonic() < deadline:
            if ended is not None and (last_tick >= (ticks or 0) or time.monotonic() - ended > 2.0):
                break  # the run is over and its last record is in (or is not coming)
            if not started:
                for data in link.fetch(keys.start(args.world), timeout=0.2):
                    try:
                        msg = decode(data)
                    except ProtocolError:
                        continue
                    if isinstance(msg, m.Start):
                        sink.on_message(msg)
                        started = True
                        ticks = None
                        catch_up()
            try:
                kind, key, data = link.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind != "msg":
                continue
            try:
                if key.endswith("/events"):
                    record = decode_record(data)
                    if started:
                        log_records([record])
                    else:
                        pending.append(record)
                    last_tick = max(last_tick, record.tick)
                    continue
                msg = decode(data)
            except ProtocolError as exc:
                log.warning("ignored: %s", exc)
                continue
            if isinstance(msg, m.Start) and not started:
                sink.on_message(msg)
                started = True
                catch_up()
            elif isinstance(msg, m.End):
                ended, ticks = time.monotonic(), msg.tick
            else:
                sink.on_message(msg)
    except KeyboardInterrupt:
        pass
    finally:
        sink.finish()
        link.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def snapshot_main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-snapshot``: a PNG of a recording in Rerun's headless viewer.

    Needs a Vulkan driver; a software one works (Debian: mesa-vulkan-drivers libvulkan1
    libegl1 libgl1-mesa-dri).
    """
    p = OneLineParser(prog="karma-snapshot", description="Render a recording to a PNG with Rerun's headless viewer.")
    p.add_argument("recording", help="an .rrd file")
    p.add_argument("png", help="where the picture goes")
    p.add_argument("--tick", type=int, default=None, help="the tick to show (default: the last)")
    p.add_argument("--port", type=int, default=9877, help="port of the headless viewer")
    args = p.parse_args(argv)
    import os
    from pathlib import Path

    if not Path(args.recording).is_file():
        p.error(f"no recording at {args.recording}")
    import_viz()
    import rerun.experimental as rrx

    # keep the viewer's analytics config and data out of the user's home
    scratch = Path(args.png).resolve().parent / ".rerun-home"
    os.environ.setdefault("XDG_CONFIG_HOME", str(scratch / "config"))
    os.environ.setdefault("XDG_DATA_HOME", str(scratch / "data"))
    exe = Path(sys.executable).parent / "rerun"
    try:
        viewer = rrx.ViewerClient.spawn(headless=True, port=args.port,
                                        executable_path=str(exe) if exe.exists() else None)
    except Exception as exc:
        sys.stderr.write(f"karma-snapshot: cannot start the headless viewer: {exc}\n")
        return 1
    try:
        viewer.open(args.recording)
        time.sleep(2.0)  # let the viewer load the recording before moving the time cursor
        if args.tick is not None:
            viewer.set_time("tick", sequence=args.tick)
            time.sleep(1.0)
        viewer.save_screenshot(args.png)
    except Exception as exc:
        sys.stderr.write(f"karma-snapshot: {exc} (a Vulkan driver is needed: apt-get install mesa-vulkan-drivers)\n")
        return 1
    finally:
        viewer.quit()
    print(f"karma-snapshot: wrote {args.png}")
    return 0
