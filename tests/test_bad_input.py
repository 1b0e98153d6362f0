"""Broken scenario files through the CLI: exit code 1, one clear message, never a traceback.

Every case writes one scenario file into tmp_path (the paper's obstacle scenario, modified as a
mapping or as raw text) and runs ``kbplan solve FILE --no-plots --out DIR/r.h5``. Each must
exit with code 1, print a message naming the file, the field path and the bad value (the
substrings each case lists), print no traceback, and write no result file.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from kbplan.cli import app

ROOT = Path(__file__).resolve().parents[1]
BASE_FILE = ROOT / "scenarios" / "paper_static_obstacles.yaml"
BASE_TEXT = BASE_FILE.read_text()
BASE: dict = yaml.safe_load(BASE_TEXT)
START = BASE["task"]["start"]["payload"]
GOAL = BASE["task"]["goal"]["payload"]


# -- case builders -----------------------------------------------------------------------------
# A case is (content, expected substrings). content: a function mutating a deep copy of BASE in
# place (the file is the YAML dump of the result), or a function of tmp_path returning the raw
# text / bytes of the file.
class Mutation:
    """Changes a deep copy of BASE in place."""

    def __init__(self, fn: Callable[[dict], None]) -> None:
        self.fn = fn

    def __call__(self, d: dict) -> None:
        self.fn(d)


def _walk(d: Any, path: str) -> tuple[Any, str | int]:
    parts: list[str | int] = [int(p) if p.isdigit() else p for p in path.split(".")]
    for p in parts[:-1]:
        d = d[p]
    return d, parts[-1]


def put(path: str, value: Any) -> Mutation:
    def f(d: dict) -> None:
        node, last = _walk(d, path)
        node[last] = value
    return Mutation(f)


def delete(path: str) -> Mutation:
    def f(d: dict) -> None:
        node, last = _walk(d, path)
        del node[last]
    return Mutation(f)


def both(*muts: Mutation) -> Mutation:
    def f(d: dict) -> None:
        for m in muts:
            m(d)
    return Mutation(f)


def add_sphere(center: list[float], radius: float) -> Mutation:
    def f(d: dict) -> None:
        d["obstacles"]["spheres"].append({"name": "extra", "center": center, "radius": radius})
    return Mutation(f)


def raw(text: str | bytes) -> Callable[[Path], str | bytes]:
    return lambda _tmp: text


def sub(old: str, new: str) -> Callable[[Path], str]:
    """The base file's text with one literal replacement (the base must contain ``old``)."""
    assert BASE_TEXT.count(old) == 1, old

    return lambda _tmp: BASE_TEXT.replace(old, new)


def alias_bomb(_tmp: Path) -> str:
    """'Billion laughs': 9 levels of 10 aliases each expand to 10^9 strings."""
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 9):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 10) + "]")
    return BASE_TEXT + "\n".join(lines) + "\n"


JOINTS = {"theta1_deg": 60.0, "theta2_deg": 30.0, "theta3_deg": -30.0, "d4": 3.0}

CASES: list[Any] = [
    # --- YAML syntax and document shape
    pytest.param(raw("name: x\ntask: {start: [1, 2\n"), ["yaml syntax", "line"],
                 id="yaml-unclosed-flow"),
    pytest.param(raw("name: a\n  task: b\n c: d\n"), ["yaml syntax", "line 2"],
                 id="yaml-bad-indentation"),
    pytest.param(raw("name: a\ntask:\n\tdt: 0.1\n"), ["yaml syntax", "line 3"], id="yaml-tab"),
    pytest.param(raw('name: "unterminated\ntask: {}\n'), ["yaml syntax"],
                 id="yaml-unterminated-string"),
    pytest.param(sub("  dt: 0.1 ", "  dt: 0.1\n  dt: 0.2 "), ["duplicate key", "'dt'", "line"],
                 id="yaml-duplicate-key"),
    pytest.param(raw("- name: a\n- name: b\n"), ["(top level)", "mapping", "list"],
                 id="top-level-list"),
    pytest.param(raw("just a string\n"), ["(top level)", "mapping", "str"],
                 id="top-level-scalar"),
    pytest.param(raw(""), ["(top level)", "empty"], id="empty-file"),
    pytest.param(raw("# only a comment\n"), ["(top level)", "empty"], id="comment-only"),
    pytest.param(raw(b"name: caf\xe9\n"), ["(file)", "UTF-8"], id="not-utf8"),
    pytest.param(lambda tmp: (f'name: !!python/object/apply:os.system ["touch {tmp}/pwned"]\n'
                              + BASE_TEXT.split("\n", 2)[2]),
                 ["python/object/apply:os.system", "line 1", "only plain YAML"],
                 id="yaml-python-object-tag"),
    pytest.param(raw("name: !!python/name:os.system\n"), ["python/name:os.system"],
                 id="yaml-python-name-tag"),
    pytest.param(lambda _tmp: BASE_TEXT + "#" + "x" * 1_100_000 + "\n",
                 ["(file)", "bytes", "1000000"], id="file-too-large"),
    pytest.param(alias_bomb, ["(yaml", "alias", "nodes"], id="yaml-alias-bomb"),
    pytest.param(lambda _tmp: BASE_TEXT.replace("crane:\n", "crane: &c\n", 1)
                 .replace("  preset: default ", "  overrides: {column: *c}\n  preset: default "),
                 ["(yaml", "recursive"], id="yaml-recursive-alias"),
    pytest.param(raw("name: a\ndescription: " + "[" * 5000 + "]" * 5000 + "\n"),
                 ["(yaml", "nested too deeply"], id="yaml-deep-nesting"),
    # --- wrong types
    pytest.param(put("task.dt", "fast"), ["task.dt", "'fast'"], id="dt-string"),
    pytest.param(put("task.horizon", [5.0]), ["task.horizon", "[5.0]"], id="horizon-list"),
    pytest.param(put("obstacles.spheres", {"center": [0, 0, 0]}), ["obstacles.spheres",
                                                                   "list"],
                 id="spheres-mapping"),
    pytest.param(put("obstacles.spheres.0.center", [0.0, 10.0]),
                 ["obstacles.spheres[0].center", "too few values", "[0.0, 10.0]"],
                 id="center-two-values"),
    pytest.param(put("solver.ddp.max_iter", 2.5), ["solver.ddp.max_iter", "2.5"],
                 id="max-iter-fraction"),
    pytest.param(put("obstacles.avoid", "perhaps"), ["obstacles.avoid", "'perhaps'"],
                 id="avoid-not-bool"),
    pytest.param(put("name", "../../etc"), ["name", "'../../etc'"], id="name-with-slash"),
    pytest.param(put("name", ".."), ["name", "'..'"], id="name-dotdot"),
    # --- unknown keys
    pytest.param(put("colour", "red"), ["colour", "unknown key", "'red'"], id="unknown-top"),
    pytest.param(put("barrier.omgea", 0.1),
                 ["barrier.omgea", "unknown key", "did you mean 'omega'", "0.1"],
                 id="unknown-nested"),
    pytest.param(put("obstacles.spheres.1.radious", 0.7),
                 ["obstacles.spheres[1].radious", "unknown key", "did you mean 'radius'"],
                 id="unknown-in-list-item"),
    pytest.param(put("crane.overrides", {"payload": {"weight": 5.0}}),
                 ["crane.overrides.payload.weight", "unknown key", "5.0"],
                 id="unknown-crane-override"),
    # --- missing required fields
    pytest.param(delete("task"), ["task", "required field is missing"], id="missing-task"),
    pytest.param(delete("task.start"), ["task.start", "required field is missing"],
                 id="missing-start"),
    pytest.param(delete("name"), ["name", "required field is missing"], id="missing-name"),
    pytest.param(delete("obstacles.spheres.0.radius"),
                 ["obstacles.spheres[0].radius", "required field is missing"],
                 id="missing-radius"),
    pytest.param(put("task.start", {}), ["task.start", "exactly one"], id="start-empty"),
    # --- out of range
    pytest.param(put("obstacles.spheres.0.radius", -0.5),
                 ["obstacles.spheres[0].radius", "-0.5", "greater than 0"], id="radius-negative"),
    pytest.param(put("obstacles.spheres.2.radius", 0), ["obstacles.spheres[2].radius", "(got 0)"],
                 id="radius-zero"),
    pytest.param(put("obstacles.d_safe", -0.1), ["obstacles.d_safe", "-0.1"],
                 id="d-safe-negative"),
    pytest.param(put("bounds.d4", [5.0, 1.0]), ["bounds.d4", "5.0", "1.0"], id="d4-lo-above-hi"),
    pytest.param(put("bounds.d8", [1.0, 1.0]), ["bounds.d8", "lower 1.0", "upper 1.0"],
                 id="d8-empty-range"),
    pytest.param(put("bounds.u_min.1", 2.0e6), ["bounds.u_min[1]", "2000000.0", "u_max[1]"],
                 id="u-min-above-u-max"),
    pytest.param(put("task.dt", 0), ["task.dt", "(got 0)", "greater than 0"], id="dt-zero"),
    pytest.param(put("task.dt", -0.1), ["task.dt", "-0.1"], id="dt-negative"),
    pytest.param(put("task.horizon", 5.05), ["task.horizon", "5.05", "multiple", "task.dt"],
                 id="horizon-not-multiple"),
    pytest.param(put("task.horizon", 0.1), ["task.horizon", "0.1", "at least 2"],
                 id="horizon-one-step"),
    pytest.param(put("task.dt", 1.0e-320), ["task.horizon", "1e-320", "steps"],
                 id="dt-subnormal"),
    pytest.param(put("task.horizon", 1.0e308), ["task.horizon", "1e+308", "steps"],
                 id="horizon-huge"),
    pytest.param(put("bounds.phi_max_deg", 75.0), ["bounds.phi_max_deg", "75.0", "60"],
                 id="phi-max-too-large"),
    pytest.param(put("bounds.phi_max_deg", -5), ["bounds.phi_max_deg", "-5"],
                 id="phi-max-negative"),
    pytest.param(put("barrier.delta", 1.5), ["barrier.delta", "1.5"], id="delta-above-one"),
    pytest.param(put("solver.ddp.max_iter", 0), ["solver.ddp.max_iter", "(got 0)"],
                 id="max-iter-zero"),
    pytest.param(put("task.outer_boom_angle_deg", 95), ["task.outer_boom_angle_deg", "95"],
                 id="outer-angle-out-of-range"),
    # --- NaN and infinity (YAML .nan / .inf) in several places
    pytest.param(sub("  dt: 0.1 ", "  dt: .nan "), ["task.dt", "nan"], id="dt-nan"),
    pytest.param(sub("  horizon: 5.0 ", "  horizon: .inf "), ["task.horizon", "inf"],
                 id="horizon-inf"),
    pytest.param(sub("center: [0.0, 10.0, 3.0]", "center: [0.0, .NaN, 3.0]"),
                 ["obstacles.spheres[0].center[1]", "nan"], id="center-nan"),
    pytest.param(sub("u_max: [1.0e6,", "u_max: [-.inf,"), ["bounds.u_max[0]", "-inf"],
                 id="u-max-minus-inf"),
    pytest.param(sub("start: {payload: [4.7321, 8.1962, 3.0]}",
                     "start: {payload: [4.7321, 8.1962, .nan]}"),
                 ["task.start.payload[2]", "nan"], id="start-nan"),
    pytest.param(sub("  Q: 1.0 ", "  Q: .nan "),
                 ["weights.Q: Input should be a finite number", "nan"], id="weight-nan"),
    pytest.param(sub("  omega: 0.1 ", "  omega: .inf "), ["barrier.omega", "inf"],
                 id="omega-inf"),
    pytest.param(put("crane.overrides", {"payload": {"mass": float("nan")}}),
                 ["crane.overrides.payload.mass", "nan"], id="crane-mass-nan"),
    # --- start and goal
    pytest.param(add_sphere(START, 0.5), ["task.start", "obstacles.spheres[3]", "4.7321"],
                 id="start-inside-obstacle"),
    pytest.param(add_sphere(GOAL, 0.5), ["task.goal", "obstacles.spheres[3]", "-4.7321"],
                 id="goal-inside-obstacle"),
    pytest.param(add_sphere([GOAL[0], GOAL[1], GOAL[2] + 0.55], 0.5),
                 ["task.goal", "obstacles.spheres[3]", "d_safe"], id="goal-within-d-safe"),
    pytest.param(put("task.goal.payload", [30.0, 0.0, 3.0]),
                 ["task.goal.payload", "unreachable", "30"], id="goal-unreachable"),
    pytest.param(put("task.start.payload", [0.0, 0.0, 3.0]),
                 ["task.start.payload", "unreachable", "slewing axis"], id="start-on-axis"),
    pytest.param(put("task.goal", {"joints": {**JOINTS, "d4": 7.0}}),
                 ["task.goal.joints", "unreachable", "d4 = 7"], id="goal-joints-beyond-d4"),
    pytest.param(put("task.start.joints", JOINTS), ["task.start", "exactly one", "payload"],
                 id="start-payload-and-joints"),
    pytest.param(put("task.goal.joints", {"theta1_deg": 1.0}),
                 ["task.goal.joints.theta2_deg", "required field is missing"],
                 id="goal-joints-incomplete"),
    # --- the crane
    pytest.param(put("crane.overrides", {"inner_cylinder": {"length_closed": 10.0}}),
                 ["task.start.payload", "unreachable", "d6"], id="crane-cylinder-too-long"),
    pytest.param(put("crane.overrides", {"payload": {"mass": -1000.0}}),
                 ["crane.overrides.payload.mass", "-1000.0"], id="crane-negative-mass"),
    pytest.param(put("crane.overrides", {"outer_cylinder": {"barrel_com": 5.0}}),
                 ["outer_cylinder.barrel_com", "5.0", "1.94"], id="crane-barrel-com-beyond"),
    pytest.param(put("crane.overrides", {"column": {"pivot": [0.0, -1.0]}}),
                 ["crane.column.pivot", "-1.0"], id="crane-pivot-below-base"),
    pytest.param(put("crane.preset", "liebherr"), ["crane.preset", "'liebherr'", "default"],
                 id="crane-unknown-preset"),
    pytest.param(put("crane", {"preset": "default", "path": "my_crane.yaml"}),
                 ["crane", "exactly one"], id="crane-preset-and-path"),
    pytest.param(put("crane", {"path": "no_such_crane.yaml"}),
                 ["crane.path", "no_such_crane.yaml"], id="crane-path-missing"),
    pytest.param(put("crane.overrides", 5), ["crane.overrides", "(got 5)"],
                 id="crane-overrides-not-mapping"),
    # --- solver and cost settings
    pytest.param(put("task.integrator", "rk5"), ["task.integrator", "'rk5'", "'euler'"],
                 id="bad-integrator"),
    pytest.param(put("barrier.schedule", "exponential"),
                 ["barrier.schedule", "'exponential'", "'shrink'"], id="bad-barrier-schedule"),
    pytest.param(put("barrier.omega_min", 1.0), ["barrier.omega_min", "1.0", "barrier.omega"],
                 id="omega-min-above-omega"),
    pytest.param(put("weights.Q", [1.0, 1.0, 1.0]), ["weights.Q", "20", "got 3"],
                 id="weights-q-wrong-length"),
    pytest.param(put("weights.R", [1e-5] * 5), ["weights.R", "4", "got 5"],
                 id="weights-r-wrong-length"),
    pytest.param(put("solver.ddp.line_search", "wolfe"),
                 ["solver.ddp.line_search", "'wolfe'"], id="bad-line-search"),
    pytest.param(put("solver.ddp.max_alpha", 0.5), ["solver.ddp.max_alpha", "0.5"],
                 id="max-alpha-below-one"),
    pytest.param(put("solver.ddp.extrapolate", 1.0), ["solver.ddp.extrapolate", "1.0"],
                 id="extrapolate-not-above-one"),
    pytest.param(both(put("solver.ddp.reg_min", 1.0), put("solver.ddp.reg_max", 1e-3)),
                 ["solver.ddp.reg_min", "reg_max"], id="reg-min-above-reg-max"),
    # verify cases the simulation cannot run: refused before the solve (they raised a
    # traceback after it, and no result was written)
    pytest.param(put("verify", [{"feedback": "gains", "dt": 0.003}]),
                 ["verify[0].dt", "0.003", "task.dt"], id="verify-dt-not-dividing"),
    pytest.param(put("verify", [{"feedback": "gains", "delay_s": 0.0015}]),
                 ["verify[0].delay_s", "0.0015", "multiple"], id="verify-delay-off-grid"),
    pytest.param(put("verify", [{"name": "a"}, {"name": "a", "mass_scale": 1.1}]),
                 ["verify[1].name", "'a'"], id="verify-duplicate-name"),
    # a boolean where a number belongs: read as 1 or 0 before (horizon: yes planned 1 s)
    pytest.param(put("task.horizon", True), ["task.horizon", "boolean", "True"],
                 id="bool-horizon"),
    pytest.param(put("solver.ddp.max_iter", True), ["solver.ddp.max_iter", "boolean"],
                 id="bool-max-iter"),
    pytest.param(put("obstacles.spheres.0.radius", True),
                 ["obstacles.spheres[0].radius", "boolean"], id="bool-radius"),
    pytest.param(put("task.start.payload.2", False), ["task.start.payload[2]", "boolean"],
                 id="bool-coordinate"),
    pytest.param(put("crane.overrides", {"payload": {"mass": True}}),
                 ["crane.overrides.payload.mass", "boolean"], id="bool-crane-number"),
    pytest.param(put("verify", [{"mass_scale": True}]), ["verify[0].mass_scale", "boolean"],
                 id="bool-verify-scale"),
]


# -- running ----------------------------------------------------------------------------------
runner = CliRunner()


def materialize(tmp_path: Path, content: Mutation | Callable[[Path], str | bytes]) -> Path:
    """Write the case's file: mutators change a copy of BASE; raw builders return the text."""
    f = tmp_path / "case" / "broken.yaml"
    f.parent.mkdir()
    if isinstance(content, Mutation):
        data = copy.deepcopy(BASE)
        content(data)
        f.write_text(yaml.safe_dump(data, sort_keys=False))
    else:
        text = content(tmp_path)
        if isinstance(text, bytes):
            f.write_bytes(text)
        else:
            f.write_text(text)
    return f


def solve_cli(scenario: Path, out: Path):
    return runner.invoke(app, ["solve", str(scenario), "--no-plots", "--out", str(out)])


def assert_clean_input_error(result, expected: list[str]) -> None:
    out = result.output
    assert "Traceback" not in out, out
    assert isinstance(result.exception, SystemExit), (result.exception, out)
    assert result.exit_code == 1, out
    for s in expected:
        assert s in out, f"{s!r} not in the message:\n{out}"


@pytest.mark.parametrize(("content", "expected"), CASES)
def test_broken_scenario(tmp_path: Path, content: Callable, expected: list[str]) -> None:
    f = materialize(tmp_path, content)
    out_dir = tmp_path / "out"
    t0 = time.process_time()  # CPU: a loaded machine's wall clock says nothing
    result = solve_cli(f, out_dir / "r.h5")
    elapsed = time.process_time() - t0
    assert_clean_input_error(result, expected)
    assert str(f) in result.output  # the message names the file
    assert "iter" not in result.stdout  # rejected before any solving
    assert not out_dir.exists() or not any(out_dir.iterdir())  # no result file, no temp file
    assert not (tmp_path / "pwned").exists()  # no YAML tag ever ran a command
    assert elapsed < 10, f"validation took {elapsed:.1f} s CPU"


def test_several_problems_are_listed_at_once(tmp_path: Path) -> None:
    data = copy.deepcopy(BASE)
    data["task"]["dt"] = -0.1
    data["barrier"]["omgea"] = 0.1
    data["obstacles"]["spheres"][1]["radius"] = -1.0
    data["task"]["integrator"] = "rk5"
    data["bounds"]["phi_max_deg"] = float("nan")
    f = tmp_path / "many.yaml"
    f.write_text(yaml.safe_dump(data, sort_keys=False))
    result = solve_cli(f, tmp_path / "r.h5")
    assert_clean_input_error(result, ["task.dt", "barrier.omgea", "obstacles.spheres[1].radius",
                                      "task.integrator", "bounds.phi_max_deg", "5 problems"])
    fields = ("task.dt", "barrier.omgea", "obstacles.spheres[1].radius", "task.integrator",
              "bounds.phi_max_deg")
    lines = [ln for ln in result.output.splitlines() if any(fd in ln for fd in fields)]
    assert len(lines) >= 3
    assert len({next(fd for fd in fields if fd in ln) for ln in lines}) == len(fields)
    assert not (tmp_path / "r.h5").exists()


def test_validate_reports_every_file(tmp_path: Path) -> None:
    """`validate` goes on after a bad file and fails overall; good files are reported ok."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(BASE_TEXT.replace("  dt: 0.1 ", "  dt: -1.0 "))
    result = runner.invoke(app, ["validate", str(BASE_FILE), str(bad), str(BASE_FILE)])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    assert result.output.count("ok ") == 2
    assert "task.dt" in result.output and "-1.0" in result.output
