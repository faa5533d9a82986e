"""POGEMA as the host of a :class:`sim.fleet.Fleet`: its lifelong environment on one of our
maps, its own goals and its own throughput metric, our planner choosing every action.

POGEMA has no headings: with our rotating robots a turn is an idle step there and a forward
move a move along the heading; with ``actions="4-connected"`` (POGEMA's own setting) every
move is one of POGEMA's. Its soft collision system has our vertex and swap rules, so a collision-free
plan runs in POGEMA exactly as planned (checked at every step).
"""

from __future__ import annotations

from karma_dmapf.engine.maps import Map, resolve
from karma_dmapf.engine.types import Action
from karma_dmapf.sim.fleet import Fleet

#: POGEMA's actions for a move along each of our headings (N, E, S, W): up, right, down, left
POGEMA_MOVE = (1, 4, 2, 3)


def pogema_action(action: int, heading: int) -> int:
    """POGEMA's action for one of ours: a forward move along the heading or a 4-connected move
    is a move, a turn or a wait an idle step."""
    if action == Action.FORWARD:
        return POGEMA_MOVE[heading]
    if action >= Action.MOVE_N:
        return POGEMA_MOVE[action - Action.MOVE_N]
    return 0


def pogema_map(floor: Map) -> str:
    """The map as POGEMA reads it: '#' obstacles, '.' free, the top row first."""
    h = floor.height
    return "\n".join("".join("#" if x * h + y in floor.blocked else "." for x in range(floor.width))
                     for y in range(h - 1, -1, -1))


def run_in_pogema(map_name: str, agents: int, steps: int, policy: str = "karma", seed: int = 0,
                  **settings) -> dict:
    """One lifelong POGEMA episode driven by our fleet: POGEMA's throughput, the goals our
    host loop counted, and the fleet's own count."""
    from pogema import GridConfig, pogema_v0  # an optional dependency (the pogema extra)

    floor = resolve(map_name)
    h = floor.height
    env = pogema_v0(GridConfig(map=pogema_map(floor), num_agents=agents, on_target="restart",
                               collision_system="soft", observation_type="MAPF", max_episode_steps=steps,
                               seed=seed, obs_radius=1))
    env.reset(seed=seed)

    def ours(rc) -> tuple[int, int]:
        return int(rc[1]), h - 1 - int(rc[0])

    starts = [ours(p) for p in env.grid.get_agents_xy(ignore_borders=True)]
    fleet = Fleet(map_name, starts=starts, policy=policy, seed=seed, **settings)
    positions, reached, info = starts, 0, [{}]
    for _ in range(steps):
        goals = [ours(t) for t in env.grid.get_targets_xy(ignore_borders=True)]
        actions = fleet.step(goals, positions=positions)
        moves = [pogema_action(a, p[2]) for a, p in zip(actions, fleet.positions)]
        _, rewards, _, truncated, info = env.step(moves)
        reached += int(sum(rewards))
        positions = [ours(p) for p in env.grid.get_agents_xy(ignore_borders=True)]
        if all(truncated):
            break
    metrics = info[0].get("metrics", {})
    return {"pogema_throughput": float(metrics.get("avg_throughput", float("nan"))), "goals": reached,
            "fleet_goals": fleet.goals_reached, "steps": fleet.steps}
