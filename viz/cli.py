"""``karma-viz``: watch a running world over Zenoh in Rerun, live or into an .rrd file."""

from __future__ import annotations

import logging
import queue
import signal
import sys
import time

from karma_dmapf.cli.options import OneLineParser, add_viewer_arguments, add_zenoh_arguments, port, seconds
from karma_dmapf.cli.zenoh import zenoh_config
from karma_dmapf.protocol import keys
from karma_dmapf.protocol.messages import VIEWER

log = logging.getLogger(__name__)



def import_viz():
    """The viz package, or a clear SystemExit saying how to install it."""
    try:
        import rerun  # noqa: F401

        from karma_dmapf.viz import sink
    except ImportError:
        sys.stderr.write("karma: the Rerun viewer is not installed; install the viz extra: "
                         "pip install 'karma-dmapf[viz]'  (or: python3 dev.py sim, which does)\n")
        raise SystemExit(2) from None
    return sink


class Watcher:
    """Follows one world's broadcasts and event records into a Rerun sink, each tick once and in
    order; the history queryable fills in what went by before this viewer listened."""

    def __init__(self, link, world: str, sink) -> None:
        self.link, self.world, self.sink = link, world, sink
        self.events_key = keys.events(world)
        self.history_key = keys.history(world)
        self.start_key = keys.start(world)
        self.started = False
        self.pending = []  # records that came before the Start
        self.logged: set[int] = set()
        self.last_tick, self.ticks, self.ended = 0, None, None

    def over(self) -> bool:
        """Whether the run is over and its last record is in (or is not coming)."""
        return self.ended is not None and (self.last_tick >= (self.ticks or 0) or time.monotonic() - self.ended > 2.0)

    def _history(self) -> list:
        from karma_dmapf.protocol.codec import ProtocolError, decode_records

        past = []
        for _key, data in self.link.fetch(self.history_key, timeout=1.0):
            try:
                past.extend(decode_records(data))
            except ProtocolError as exc:
                log.warning("ignored the history: %s", exc)
        return past

    def log_records(self, records) -> None:
        """Log records in tick order, each tick once (live records and the history may overlap)."""
        for r in sorted(records, key=lambda r: r.tick):
            if r.tick in self.logged:
                continue
            if r.tick > (max(self.logged) if self.logged else 0) + 1:
                # a record went by before this viewer was subscribed
                self.log_records([p for p in self._history() if p.tick < r.tick])
            self.logged.add(r.tick)
            self._show(self.sink.on_record, r)

    def _show(self, log_it, item) -> None:
        """Log one record or message; one that the view cannot draw is skipped, never fatal."""
        try:
            log_it(item)
        except Exception as exc:  # a malformed record (off the grid, unknown agents) must not end the viewer
            self.link.refusals.refuse(type(item).__name__, -1, "view", repr(exc))

    def _begin(self, start) -> None:
        self._show(self.sink.on_message, start)
        self.started = True
        self.log_records(self._history() + self.pending)
        self.pending.clear()

    def ask_for_start(self) -> None:
        """The Start from the coordinator's queryable, if the run has begun."""
        from karma_dmapf.protocol import messages as m

        for msg in self.link.query(self.start_key, None, timeout=0.2):
            if isinstance(msg, m.Start):
                self._begin(msg)
                return

    def take(self, key: str, data: bytes) -> None:
        """One sample from the world's keys."""
        from karma_dmapf.protocol import messages as m
        from karma_dmapf.protocol.codec import ProtocolError, decode_record

        if key == self.events_key:
            try:
                record = decode_record(data)
            except ProtocolError as exc:
                self.link.refusals.refuse("TickRecord", -1, "decode", str(exc))
                return
            if self.started:
                self.log_records([record])
            else:
                self.pending.append(record)
            self.last_tick = max(self.last_tick, record.tick)
            return
        msg = self.link.admit(key, data, None)
        if isinstance(msg, m.Start):
            if not self.started:
                self._begin(msg)
        elif isinstance(msg, m.End):
            self.ended, self.ticks = time.monotonic(), msg.tick
        elif msg is not None:
            self._show(self.sink.on_message, msg)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``karma-viz``."""
    p = OneLineParser(prog="karma-viz", description="Subscribe to a world's keys and log them to Rerun.")
    add_viewer_arguments(p)
    p.add_argument("--timeout", type=seconds, default=0.0, help="stop after this many seconds (0: at the run's end)")
    add_zenoh_arguments(p)
    args = p.parse_args(argv)
    if not (args.record or args.spawn or args.serve or args.connect_viewer):
        p.error("say where the view goes: --record FILE.rrd, --spawn, --serve or --connect-viewer URL")
    try:
        zconf = zenoh_config(args, identity=keys.VIEWER_NAME)
    except ValueError as exc:
        p.error(str(exc))
    sink_mod = import_viz()
    from karma_dmapf.protocol.link import Link

    def stop(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    link = Link(args.world, VIEWER, zconf)
    link.subscribe(keys.broadcasts(args.world))
    link.subscribe(keys.events(args.world))
    rec = sink_mod.open_recording(f"{args.world}", record=args.record, spawn=args.spawn, serve=args.serve,
                                  connect=args.connect_viewer)
    sink = sink_mod.RerunSink(rec, batch=bool(args.record))
    watch = Watcher(link, args.world, sink)
    deadline = time.monotonic() + args.timeout if args.timeout else None
    try:
        while (deadline is None or time.monotonic() < deadline) and not watch.over():
            if not watch.started:
                watch.ask_for_start()
            try:
                kind, key, data = link.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "msg":
                watch.take(key, data)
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
    p.add_argument("--port", type=port, default=9877, help="port of the headless viewer")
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
