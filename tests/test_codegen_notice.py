"""A compile is announced before it starts (what, one-time, the expected time), reported while
it runs and when it ends; a library found in the cache is not announced."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from kbplan import codegen


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("KBPLAN_CACHE", str(tmp_path))
    if codegen.compiler() is None:
        pytest.skip("no C compiler: nothing is compiled")
    return tmp_path


def _fn(name: str, n: int) -> ca.Function:
    x = ca.SX.sym("x", n)
    return ca.Function(name, [x], [ca.sin(x) * ca.cos(x) + x**3])


def test_a_compile_is_announced_then_reported_done(fresh_cache, monkeypatch) -> None:
    monkeypatch.setattr(codegen, "TICK_S", 0.01)
    events: list[dict] = []
    with codegen.reporting(events.append):
        f = codegen.compile_functions("kbplan_dyn_notice", [_fn("f_notice", 40)])
    kinds = [e["event"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "done" and set(kinds) <= {"start", "tick",
                                                                           "done"}
    assert events[0]["what"] == "the crane's dynamics" and events[0]["expected_s"] > 0
    ticks = [e["elapsed_s"] for e in events if e["event"] == "tick"]
    assert ticks == sorted(ticks) and events[-1]["elapsed_s"] >= (ticks or [0])[-1]
    assert float(f["f_notice"](0.5)[0]) == pytest.approx(np.sin(0.5) * np.cos(0.5) + 0.125,
                                                         rel=1e-12)
    # loaded from the cache in a new process (the memo forgotten): nothing announced
    codegen.forget()
    events.clear()
    with codegen.reporting(events.append):
        codegen.compile_functions("kbplan_dyn_notice", [_fn("f_notice", 40)])
    assert events == []


def test_the_default_notice_is_a_line_on_stderr(fresh_cache, capsys) -> None:
    codegen.compile_functions("kbplan_cost_notice", [_fn("f_notice2", 30)])
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("kbplan: compiling the cost and constraints (one-time, about ")
    assert err[-1].startswith("kbplan: compiled the cost and constraints in ")


def test_the_expected_time_follows_the_last_compile_of_its_kind(fresh_cache) -> None:
    big = 1_000_000
    assert codegen.expected_seconds("kbplan_roll_x", big) == pytest.approx(
        codegen.STARTUP_S + codegen.DEFAULT_S_PER_MB)
    codegen._record_time("kbplan_roll_x_123", big, codegen.STARTUP_S + 7.0)
    assert codegen.expected_seconds("kbplan_roll_other", 2 * big) == pytest.approx(
        codegen.STARTUP_S + 14.0)
    codegen._record_time("kbplan_roll_x_123", 10, 99.0)  # too small to say anything of rates
    assert codegen.expected_seconds("kbplan_roll_other", big) == pytest.approx(
        codegen.STARTUP_S + 7.0)


def test_a_long_compile_goes_to_the_background_and_later_runs_load_it(
        fresh_cache, monkeypatch) -> None:
    import time

    monkeypatch.delenv("KBPLAN_COMPILE", raising=False)
    monkeypatch.setattr(codegen, "BACKGROUND_S", 0.0)  # every compile counts as long
    events: list[dict] = []
    with codegen.reporting(events.append), codegen.background():
        vm = codegen.compile_functions("kbplan_dyn_bg", [_fn("f_bg", 40)])["f_bg"]
        again = codegen.compile_functions("kbplan_dyn_bg", [_fn("f_bg", 40)])["f_bg"]
    assert [e["event"] for e in events] == ["background", "background"]
    assert [e["already"] for e in events] == [False, True]  # one compiler, not two
    assert not vm.is_a("External") and not again.is_a("External")
    deadline = time.monotonic() + 120
    while not list(fresh_cache.glob("kbplan_dyn_bg_*.so")) and time.monotonic() < deadline:
        time.sleep(0.2)
    while list(fresh_cache.glob("*.building")) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert list(fresh_cache.glob("kbplan_dyn_bg_*.so")) and not list(fresh_cache.glob("tmp*"))
    codegen.forget()
    events.clear()
    with codegen.reporting(events.append), codegen.background():
        lib = codegen.compile_functions("kbplan_dyn_bg", [_fn("f_bg", 40)])["f_bg"]
    assert events == [] and lib.is_a("External")
    x = np.linspace(-1, 1, 40)
    assert np.array_equal(np.asarray(lib(x)), np.asarray(vm(x)))  # the same numbers
    # without background compiles (the default) the compile is waited for
    codegen.forget()
    with codegen.reporting(events.append):
        codegen.compile_functions("kbplan_dyn_bg2", [_fn("f_bg2", 40)])
    assert events[0]["event"] == "start" and events[-1]["event"] == "done"


def test_an_obstacle_library_is_named_by_its_shape_and_motion() -> None:
    from kbplan.ocp.problem import build_problem, obstacle_tag
    from kbplan.ocp.scenario import load_scenario

    p = build_problem(load_scenario("scenarios/moving_obstacle.yaml"))
    words = {codegen.describe(obstacle_tag(p, o) + "_0") for o in p.obstacles if o.planned}
    assert all(w.startswith("the constraint rows of a ") for w in words)
    assert any(w.endswith("obstacle moving at a constant velocity")
               or "on a path of" in w for w in words)
    assert codegen.describe("kbplan_obst_spherep3_zoh_full_0_0") == (
        "the constraint rows of a sphere obstacle on a path of 3 waypoints")


def test_two_processes_needing_one_library_compile_it_once(fresh_cache) -> None:
    """Parallel test workers (pytest -n) and sweep workers share the cache: while one
    compiles a library, another that needs it waits for it and loads it, no second compile
    (and never a half-written library)."""
    import subprocess
    import sys
    import textwrap

    runs = fresh_cache / "runs.txt"
    script = textwrap.dedent(f"""
        from pathlib import Path
        from kbplan import codegen
        slow = lambda src, out: ["sh", "-c", f"echo . >> {runs}; sleep 1; cp {{src}} {{out}}"]
        lib = codegen.cached_library("kbplan_dyn_lock", "int f;", "lock.c", slow)
        print(lib.read_text(), codegen.stats["compiled"], codegen.stats["loaded"])
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = sorted(p.communicate(timeout=120)[0].split() for p in procs)
    assert runs.read_text().count(".") == 1  # one compile
    assert outs == [["int", "f;", "0", "1"], ["int", "f;", "1", "0"]]
