"""Settings that come with the map (maps/profiles.toml) and settings declared once (engine/config.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest

from karma_dmapf.cli.options import OneLineParser, add_config_arguments, config_from_args, config_to_args
from karma_dmapf.engine import profiles
from karma_dmapf.engine.config import FIELD_HELP, PROFILED, SETTINGS, SimConfig
from karma_dmapf.sim.scenario import ScenarioError, load_scenario

WAREHOUSE = {"lanes": "one-way", "planning_horizon": 10, "make_way": True, "strict_swaps": True,
             "shelf_cap": 400, "right_of_way": 50}
PAPER_KEYS = ["policy", "grid", "agents", "ticks", "seed", "tau", "initial_karma", "payment", "min_balance",
              "max_balance", "delta_threshold", "loop", "step_order", "streams", "planner", "planning_horizon",
              "horizon_buffer", "max_iterations", "alpha"]
#: a MovingAI map with one block of shelves (obstacles off the outer wall), and one without
SHELVES = "type octile\nheight 5\nwidth 7\nmap\n.......\n.......\n..@@@..\n.......\n.......\n"
OPEN = "4,5\n2\n2\n1000\n.e.r.\n.....\n.....\n.r.e.\n"  # an RHCR grid


def test_the_papers_square_keeps_the_papers_rules_and_its_dict():
    cfg = SimConfig()
    assert cfg.profile_name == "paper" and cfg.from_profile == () and cfg.profile_line() == ""
    assert list(cfg.to_dict()) == PAPER_KEYS  # the paper's configurations keep their digests and caches
    assert (cfg.make_way, cfg.lanes, cfg.planning_horizon, cfg.shelf_cap, cfg.right_of_way) == (
        False, "two-way", 50, 0, 0)


def test_the_movingai_warehouse_brings_its_six_settings_and_says_so():
    cfg = SimConfig(map="warehouse-10-20-10-2-1", agents=600)
    assert {k: getattr(cfg, k) for k in WAREHOUSE} == WAREHOUSE
    assert dict(cfg.from_profile) == WAREHOUSE
    line = cfg.profile_line()
    assert line.startswith("settings from profile warehouse-10-20-10-2-1:")
    assert all(f"{k}={str(v).lower()}" in line for k, v in WAREHOUSE.items())
    # the same run as the benchmark's six flags
    assert cfg == SimConfig(map="warehouse-10-20-10-2-1", agents=600, **WAREHOUSE)


def test_a_setting_given_wins_over_the_profile_and_is_not_reported_as_its():
    cfg = SimConfig(map="warehouse-10-20-10-2-1", agents=100, shelf_cap=0, make_way=False)
    assert cfg.shelf_cap == 0 and cfg.make_way is False
    assert "shelf_cap" not in dict(cfg.from_profile) and "make_way" not in dict(cfg.from_profile)
    assert dict(cfg.from_profile)["lanes"] == "one-way"


def test_the_paper_profile_gives_the_papers_rules_on_any_map():
    cfg = SimConfig(map="kiva", agents=50, profile="paper")
    assert (cfg.make_way, cfg.strict_swaps, cfg.from_profile) == (False, False, ())
    assert cfg.profile_line() == "settings from profile paper: none"
    other = SimConfig(map="kiva", agents=50, profile="warehouse")
    assert other.lanes == "one-way" and other.planning_horizon == 10 and other.shelf_cap == 0


def test_a_users_map_gets_warehouse_with_shelves_and_open_without():
    shelves = SimConfig(map=SHELVES, agents=3)
    assert shelves.profile_name == "warehouse" and shelves.lanes == "one-way" and shelves.planning_horizon == 10
    assert shelves.shelf_cap == 0 and shelves.right_of_way == 0  # measured on the MovingAI warehouse only
    plain = SimConfig(map=OPEN, agents=3)
    assert plain.profile_name == "open" and plain.make_way and plain.lanes == "two-way"


@pytest.mark.parametrize("cfg", [
    SimConfig(map="kiva", agents=20, make_way=False),  # the paper's value where the profile has another
    SimConfig(map="kiva", agents=20, profile="paper"),
    SimConfig(map="warehouse-10-20-10-2-1", agents=20, right_of_way=7),
    SimConfig(agents=5, make_way=True),
])
def test_to_dict_gives_the_same_config_back(cfg):
    """Start messages and journals carry to_dict: the receiver must build the same run."""
    back = SimConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and {k: getattr(back, k) for k in PROFILED} == {k: getattr(cfg, k) for k in PROFILED}


def test_replace_takes_the_new_floors_profile_but_keeps_what_was_given():
    cfg = SimConfig(map="warehouse-10-20-10-2-1", agents=20, shelf_cap=10)
    square = replace(cfg, map="")
    assert (square.lanes, square.planning_horizon, square.make_way) == ("two-way", 50, False)
    assert square.shelf_cap == 10  # given, not the profile's
    assert replace(square, map="warehouse-10-20-10-2-1") == cfg


def test_every_setting_is_an_option_and_a_scenario_key_from_one_declaration():
    parser = OneLineParser()
    add_config_arguments(parser)
    dests = {a.dest for a in parser._actions if a.dest != "help"}
    assert dests == set(SETTINGS) and set(FIELD_HELP) == set(SETTINGS)
    assert all(FIELD_HELP[k] for k in SETTINGS)
    data, _, _ = load_scenario('map = "kiva"\nagents = 10\nprofile = "paper"\n')
    assert SimConfig(**data).make_way is False
    with pytest.raises(ScenarioError, match="unknown profile 'nowhere'"):
        load_scenario('profile = "nowhere"\n')
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario('from_profile = []\n')  # a record of the run, not a setting


def test_the_options_a_launcher_passes_on_leave_the_profiles_settings_to_the_profile():
    cfg = SimConfig(map="kiva", agents=20, strict_swaps=False)
    args = config_to_args(cfg, skip=())
    assert "--make-way" not in args and args[args.index("--strict-swaps") + 1] == "False"
    parser = OneLineParser()
    add_config_arguments(parser)
    back = config_from_args(parser.parse_args(args))
    assert back == cfg and back.from_profile == (("make_way", True),)


def test_bad_settings_name_the_setting():
    for bad, msg in ((dict(profile="nowhere"), "unknown profile 'nowhere' (choose auto or paper"),
                     (dict(shelf_cap=-1), "shelf_cap must be between 0 and 1000000"),
                     (dict(make_way="yes"), "make_way must be true or false"),
                     (dict(planning_horizon=0), "planning_horizon must be between 1 and 1000"),
                     (dict(lanes="uphill"), "unknown lane rule 'uphill'")):
        with pytest.raises(ValueError, match=msg.replace("(", r"\(")):
            SimConfig(**bad)


@pytest.mark.parametrize("text, msg", [
    ('[paper]\n[a]\nbase = "b"\n[b]\nbase = "a"\n', "is its own base"),
    ('[paper]\n[a]\npolicy = "karma"\n', "profile 'a' sets policy, which a profile may not"),
    ('[a]\nmake_way = true\n', "the profile 'paper' must exist and set nothing"),
    ('[paper]\n[a]\nbase = "nowhere"\n', "no profile 'nowhere'"),
    ('[paper\n', "profiles.toml: "),
])
def test_a_bad_profiles_file_is_one_clear_error(text, msg):
    with pytest.raises(profiles.ProfileError, match=msg):
        profiles.parse(text, frozenset(PROFILED))


def test_karma_sim_prints_the_profile_first_and_records_it(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--map", "warehouse-10-20-10-2-1",
                           "--agents", "8", "--ticks", "3", "--seeds", "1", "--policies", "karma", "--shelf-cap",
                           "0", "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout.splitlines()[0]
    assert first.startswith("settings from profile warehouse-10-20-10-2-1:") and "shelf_cap" not in first
    (run,) = json.loads(out.read_text())["runs"]
    assert run["profile"] == "warehouse-10-20-10-2-1"
    assert run["from_profile"] == {k: v for k, v in WAREHOUSE.items() if k != "shelf_cap"}
    assert run["config"]["shelf_cap"] == 0 or "shelf_cap" not in run["config"]
    bad = subprocess.run([sys.executable, "-m", "karma_dmapf.sim.cli", "--profile", "nowhere"], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "invalid choice: 'nowhere'" in bad.stderr and "Traceback" not in bad.stderr
