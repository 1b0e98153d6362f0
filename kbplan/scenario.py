"""The scenario API in one place: read a scenario from a file (or a shipped name), from YAML
text, or from a Python mapping; each validates it fully (every problem listed at once).

    from kbplan.scenario import load_scenario, loads_scenario, scenario_from_data

    sc = load_scenario("paper_static_obstacles")          # a shipped name, or a file path
    sc = loads_scenario(text)                             # YAML text (a result's scenario_yaml)
    sc = scenario_from_data({"name": "mine", "task": {...}}, "mine")   # a mapping
"""

from kbplan.ocp.scenario import Scenario, load_scenario, loads_scenario, scenario_from_data

__all__ = ["Scenario", "load_scenario", "loads_scenario", "scenario_from_data"]
