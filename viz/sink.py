"""A Rerun sink for the event stream: the grid, agents, paths, tasks, negotiations, Karma.

It consumes protocol messages (Start, Trajectory) and the coordinator's per-tick event records,
so it works the same on the in-process simulator and on a live Zenoh world.
"""

from __future__ import annotations

import math

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from karma_dmapf.engine.config import SimConfig
from karma_dmapf.engine.grid import grid_for
from karma_dmapf.engine.reservations import Trajectory
from karma_dmapf.engine.results import TickRecord
from karma_dmapf.engine.types import DIRS, Status
from karma_dmapf.protocol import messages as m

STATUS_COLOURS = {Status.IDLE: (120, 120, 120), Status.PICKUP: (0, 114, 178), Status.CARRY: (213, 94, 0)}
BORDER, FLOOR, OBSTACLE = (95, 95, 105), (235, 235, 228), (40, 40, 48)
PICKUP_COLOUR, DELIVERY_COLOUR = (230, 159, 0), (0, 158, 115)
LANE_COLOUR = (86, 180, 233, 160)
CLAIM_COLOUR = (204, 121, 167, 150)  # the cells a robot has the right of way to


def blueprint() -> rrb.Blueprint:
    """The default layout: the warehouse beside the plots and the event log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="warehouse"),
            rrb.Vertical(
                # counts and delays differ by an order of magnitude: one axis each
                rrb.TimeSeriesView(origin="metrics/tasks", name="completed tasks"),
                rrb.TimeSeriesView(origin="metrics/delay", name="delay (ticks)"),
                rrb.TimeSeriesView(origin="karma", name="Karma balances"),
                rrb.TextLogView(origin="events", name="negotiations and violations"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RerunSink:
    """Logs one run into a RecordingStream on the ``tick`` timeline."""

    def __init__(self, rec: rr.RecordingStream, batch: bool = True) -> None:
        self.rec = rec
        self.batch = batch
        self._rows: dict[str, dict] = {}
        self._balances: list[tuple[int, list[tuple[int, float]]]] = []
        self.grid = None
        self.trajs: dict[int, Trajectory] = {}
        self.tasks: dict[int, dict] = {}
        self.delays: dict[int, float] = {}
        self.completed = 0
        self.negotiations = 0
        self.claims: dict[int, list[tuple[int, int]]] | None = None  # tick -> claimed cells (with claims)

    def _p(self, x: int, y: int) -> tuple[float, float]:
        # Cell (x, y) is the floor image's pixel; Rerun's 2D views draw y downwards, so the
        # warehouse's north (+y) is drawn up.
        return x + 0.5, self.grid.height - 0.5 - y

    # ------------------------------------------------------------------ inputs
    def on_message(self, msg: m.Message) -> None:
        """Start, Trajectory and Tick messages (a Tick's claims); everything else is ignored."""
        if isinstance(msg, m.Start):
            self.start(SimConfig.from_dict(msg.config))
        elif isinstance(msg, m.Tick) and self.claims is not None:
            self.claims[msg.tick] = [xy for claim in msg.claims for xy in claim.cells]
        elif isinstance(msg, m.Trajectory) and self.grid is not None:
            old = self.trajs.get(msg.agent)
            if old is None or msg.version > old.version:
                self.trajs[msg.agent] = Trajectory.build(self.grid, msg.agent, msg.version, msg.t0,
                                                         self.grid.cell(msg.x, msg.y), msg.heading, msg.actions)

    def start(self, config: SimConfig) -> None:
        """The static world, logged once: the floor (border ring, shelves and other obstacles
        distinct from the task area), the cell lines, the stations and the one-way lanes."""
        self.grid = grid_for(config)
        g, w, h = self.grid, self.grid.width, self.grid.height
        # one pixel per cell
        img = np.zeros((h, w, 3), dtype=np.uint8)
        for c in range(g.cells):
            img[h - 1 - g.ys[c], g.xs[c]] = (OBSTACLE if c in g.blocked else
                                            BORDER if g.size is not None and g.is_border(c) else FLOOR)
        self.rec.log("world/floor", rr.Image(img, draw_order=-10.0), static=True)
        lines = [[(k, 0), (k, h)] for k in range(w + 1)] + [[(0, k), (w, k)] for k in range(h + 1)]
        self.rec.log("world/floor/cells", rr.LineStrips2D(lines, radii=0.015, colors=[(150, 150, 150)] * len(lines),
                                                          draw_order=-9.0), static=True)
        if config.map:  # the stations of a map (on the paper's square every inner cell is one)
            for name, cells, colour in (("pickups", g.pickup_cells, PICKUP_COLOUR),
                                        ("deliveries", g.delivery_cells, DELIVERY_COLOUR)):
                if name == "deliveries" and cells is g.pickup_cells:
                    continue
                self.rec.log(f"world/stations/{name}", rr.Boxes2D(
                    centers=[self._p(g.xs[c], g.ys[c]) for c in cells], sizes=[(0.9, 0.9)],
                    colors=[(*colour, 40)], radii=0.02, draw_order=-8.0), static=True)
        if g.against:  # one arrow per one-way move: the way back into each forbidden move's cell
            ways = [(g.bwd[(code >> 2) * 4 + ((code & 3) ^ 2)], (code & 3) ^ 2) for code in sorted(g.against)]
            self.rec.log("world/lanes", rr.Arrows2D(
                origins=[self._p(g.xs[c] - 0.25 * DIRS[d][0], g.ys[c] - 0.25 * DIRS[d][1]) for c, d in ways],
                vectors=[(0.5 * DIRS[d][0], -0.5 * DIRS[d][1]) for _, d in ways],
                colors=[LANE_COLOUR], radii=0.03, draw_order=-7.0), static=True)
        # Styles that are the same for every instance and tick are logged once, statically (one
        # value serves all instances); each tick then carries only what changes, and the
        # component that fixes the instance count (positions, centres and sizes, strips).
        static = self.rec.log
        static("world/agents", rr.Boxes2D.from_fields(radii=[0.04], show_labels=True, draw_order=3.0), static=True)
        static("world/agents/body", rr.Points2D.from_fields(radii=[0.3], draw_order=2.9), static=True)
        static("world/agents/heading", rr.Arrows2D.from_fields(colors=[(255, 255, 255)], draw_order=4.0), static=True)
        static("world/paths", rr.LineStrips2D.from_fields(radii=[0.05], draw_order=2.0), static=True)
        static("world/tasks/pickups", rr.Points2D.from_fields(radii=[0.16], colors=[PICKUP_COLOUR], draw_order=1.0),
               static=True)
        static("world/tasks/deliveries", rr.Points2D.from_fields(radii=[0.10], colors=[DELIVERY_COLOUR],
                                                                 draw_order=1.0), static=True)
        static("world/tasks/links", rr.LineStrips2D.from_fields(radii=[0.03], colors=[DELIVERY_COLOUR], draw_order=1.5),
               static=True)
        static("world/negotiations", rr.LineStrips2D.from_fields(radii=[0.06], draw_order=2.5), static=True)
        static("world/violations", rr.Points2D.from_fields(radii=[0.45], colors=[(255, 0, 0)], draw_order=5.0),
               static=True)
        if config.right_of_way:
            self.claims = {}
            static("world/claims", rr.Points2D.from_fields(radii=[0.42], colors=[CLAIM_COLOUR], draw_order=0.5),
                   static=True)
        self.rec.log("run", rr.TextDocument(
            f"{config.policy} on {config.map_name if config.map else f'{config.grid}x{config.grid}'} "
            f"({self.grid.width}x{self.grid.height}{'' if config.map else ' with border'}), "
            f"{config.agents} agents, T = {config.ticks}, seed {config.seed}, tau = {config.tau}"), static=True)

    def _emit(self, entity: str, cls, t: int, **components) -> None:
        """Log now (live), or keep the row to send as columns at the end (a file: much faster)."""
        if not self.batch:
            self.rec.set_time("tick", sequence=t)
            self.rec.log(entity, cls.from_fields(**components))
            return
        row = self._rows.get(entity)
        if row is None:
            row = self._rows[entity] = {"cls": cls, "ticks": [], "lengths": [], "data": {k: [] for k in components}}
        first = next(iter(components.values()))
        row["ticks"].append(t)
        row["lengths"].append(len(first) if isinstance(first, list) else 1)
        for k, v in components.items():
            if isinstance(v, list):
                row["data"][k].extend(v)
            else:
                row["data"][k].append(v)

    def on_record(self, rec: TickRecord) -> None:
        """Everything that happened in one tick."""
        if self.grid is None:
            return
        g, emit, t = self.grid, self._emit, rec.tick
        xy = {a.agent: self._p(a.x, a.y) for a in rec.agents}
        colours = [STATUS_COLOURS.get(a.status, (0, 0, 0)) for a in rec.agents]
        centres = [xy[a.agent] for a in rec.agents]
        emit("world/agents", rr.Boxes2D, t, centers=centres, half_sizes=[(0.38, 0.38)] * len(centres),
             colors=colours, labels=[str(a.agent) for a in rec.agents])
        emit("world/agents/body", rr.Points2D, t, positions=centres, colors=colours)
        if not g.four:  # a 4-connected robot has no orientation to show
            emit("world/agents/heading", rr.Arrows2D, t, origins=centres,
                 vectors=[(DIRS[a.heading][0] * 0.34, -DIRS[a.heading][1] * 0.34) for a in rec.agents])
        strips, colours = [], []
        for a in rec.agents:
            traj = self.trajs.get(a.agent)
            if traj is not None:
                cells = traj.cells_from(t)
                if len(cells) > 1:
                    strips.append([self._p(g.xs[c], g.ys[c]) for c in cells])
                    colours.append(STATUS_COLOURS.get(a.status, (0, 0, 0)))
        emit("world/paths", rr.LineStrips2D, t, strips=strips, colors=colours)
        self._tasks(rec, xy)
        self._negotiations(rec, xy)
        emit("world/violations", rr.Points2D, t, positions=[self._p(v.x, v.y) for v in rec.violations])
        if self.claims is not None:
            emit("world/claims", rr.Points2D, t, positions=[self._p(x, y) for x, y in self.claims.pop(t, [])])
        for v in rec.violations:
            emit("events/violations", rr.TextLog, t, text=f"t={t}: {v.kind} of agents {v.agents} at ({v.x}, {v.y})",
                 level="ERROR")
        cums = list(self.delays.values())
        emit("metrics/tasks/completed", rr.Scalars, t, scalars=float(self.completed))
        emit("metrics/delay/mean_task_delay", rr.Scalars, t,
             scalars=(sum(cums) / max(1, self.completed)) if cums else math.nan)
        emit("metrics/delay/std_cumulative_delay", rr.Scalars, t, scalars=float(np.std(cums)) if cums else math.nan)
        if self.batch:
            # one row of every balance per tick, split into per-agent series at the end
            self._balances.append((t, [(a.agent, float(a.balance)) for a in rec.agents]))
        else:
            for a in rec.agents:
                emit(f"karma/balance/{a.agent}", rr.Scalars, t, scalars=float(a.balance))

    def _tasks(self, rec: TickRecord, xy) -> None:
        g, emit, t = self.grid, self._emit, rec.tick
        for e in rec.tasks:
            if e.kind == "spawned":
                self.tasks[e.task] = {"pickup": e.a, "delivery": e.b, "agent": None, "assigned": None,
                                      "picked": False, "min": 0}
            task = self.tasks.get(e.task)
            if task is None:
                continue  # spawned before this viewer joined
            if e.kind == "assigned":
                task["agent"], task["assigned"], task["min"] = e.agent, t, task["min"] + e.a
            elif e.kind == "picked":
                task["picked"], task["min"] = True, task["min"] + e.a
            elif e.kind == "delivered":
                if task["assigned"] is not None:  # a viewer that joined late may not know when
                    delay = t - task["assigned"] - task["min"]
                    self.delays[e.agent] = self.delays.get(e.agent, 0.0) + delay
                self.completed += 1
                del self.tasks[e.task]
        pick = [self._p(g.xs[k["pickup"]], g.ys[k["pickup"]]) for k in self.tasks.values() if not k["picked"]]
        drop = [self._p(g.xs[k["delivery"]], g.ys[k["delivery"]]) for k in self.tasks.values()]
        emit("world/tasks/pickups", rr.Points2D, t, positions=pick)
        emit("world/tasks/deliveries", rr.Points2D, t, positions=drop)
        links = [[xy[k["agent"]], self._p(g.xs[k["delivery"]], g.ys[k["delivery"]])]
                 for k in self.tasks.values() if k["picked"] and k["agent"] in xy]
        emit("world/tasks/links", rr.LineStrips2D, t, strips=links)

    def _negotiations(self, rec: TickRecord, xy) -> None:
        emit, t = self._emit, rec.tick
        lines, colours = [], []
        for n in rec.negotiations:
            self.negotiations += 1
            di = "inf" if n.delta_i is None else n.delta_i
            dj = "inf" if n.delta_j is None else n.delta_j
            paid = ""
            if n.payment:
                paid = f", {abs(n.payment):g} Karma to {n.other if n.payment > 0 else n.planner}"
            text = (f"t={t} planner {n.planner} vs {n.other} (round {n.round}): Δi={di} Δj={dj}"
                    f"{' (idle)' if n.idle else ''} → {'other yields' if n.other_yields else 'planner yields'}"
                    f"{' by coin' if n.coin is not None else ''}{paid}")
            emit("events/negotiations", rr.TextLog, t, text=text, level="INFO")
            if n.planner in xy and n.other in xy:
                lines.append([xy[n.planner], xy[n.other]])
                colours.append((204, 121, 167) if n.other_yields else (86, 180, 233))
        emit("world/negotiations", rr.LineStrips2D, t, strips=lines, colors=colours)

    def finish(self) -> None:
        """Send the kept rows as columns and flush."""
        for entity, row in self._rows.items():
            cols = row["cls"].columns(**row["data"])
            if row["cls"] is not rr.Scalars and row["cls"] is not rr.TextLog:
                cols = cols.partition(row["lengths"])
            self.rec.send_columns(entity, indexes=[rr.TimeColumn("tick", sequence=row["ticks"])], columns=cols)
        self._rows = {}
        series: dict[int, tuple[list[int], list[float]]] = {}
        for t, row in self._balances:
            for aid, b in row:
                ticks, values = series.setdefault(aid, ([], []))
                ticks.append(t)
                values.append(b)
        for aid, (ticks, values) in sorted(series.items()):
            self.rec.send_columns(f"karma/balance/{aid}", indexes=[rr.TimeColumn("tick", sequence=ticks)],
                                  columns=rr.Scalars.columns(scalars=values))
        self._balances = []
        self.rec.flush()


def open_recording(name: str, record: str | None = None, spawn: bool = False, serve: bool = False,
                   connect: str | None = None) -> rr.RecordingStream:
    """A RecordingStream writing to a file, a spawned viewer, a gRPC server or a remote viewer."""
    rec = rr.RecordingStream("karma-dmapf", recording_id=name)
    bp = blueprint()
    if record:
        rec.save(record, default_blueprint=bp)
    elif spawn:
        rec.spawn(default_blueprint=bp)
    elif serve:
        url = rec.serve_grpc(default_blueprint=bp)
        print(f"karma: Rerun gRPC server at {url} (open it with: rerun --connect {url})", flush=True)
    elif connect:
        rec.connect_grpc(connect, default_blueprint=bp)
    return rec
