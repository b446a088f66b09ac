"""The public engine (cosim.Simulation): stepping, state views, one live trial per process, plug-in
planners and fusion rules by registry name or "module:attr", observers and stage timings."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.engine import STAGES, StageTimes
from cosim.planning import PLANNERS

REPO = Path(__file__).resolve().parents[1]


def strip(s: dict) -> dict:
    return {k: v for k, v in s.items() if k != "timing"}


@pytest.fixture(scope="module")
def lab():
    return cosim.load_scenario(None, ["sim.max_time_s=40"])


def test_stepping_tick_by_tick_or_in_chunks_gives_the_summary_of_run(lab):
    ref = cosim.run_trial(lab, 7)
    assert ref["status"] == "captured"
    for chunk in (1, 7):
        with cosim.Simulation(lab, 7) as sim:
            sim.reset()
            n = 0
            while sim.step(chunk):
                n += 1
            assert strip(sim.summary()) == strip(ref)
            assert n >= ref["steps"] // chunk - 1
            assert not sim.step()  # a finished trial stays finished


def test_state_views_are_read_only_and_follow_the_trial(lab):
    with cosim.Simulation(lab, 2) as sim:
        st = sim.reset()
        assert st.tick == 0 and st.status == "running"
        sim.step(20)  # one camera period at the defaults
        assert st.tick == 20 and st.t == pytest.approx(1.0)
        pmf, parts = st.pmf, st.particles
        assert pmf.shape == (2, sim.net.n_edges) and np.allclose(pmf.sum(axis=1), 1.0)
        np.testing.assert_allclose(np.bincount(parts.edge[0], parts.w[0], minlength=sim.net.n_edges), pmf[0],
                                   atol=1e-12)
        for a in (pmf, parts.w, parts.edge, st.uav_xyz, st.uav_yaw, st.paths[0], st.in_footprint, st.frame.z):
            with pytest.raises(ValueError):
                a[0] = 0
        assert st.frame.t == pytest.approx(1.0) and st.frame.z.shape == (2,)
        assert all(len(p) >= 1 for p in st.paths)
        assert 0 <= st.target_edge < sim.net.n_edges


def test_a_second_live_simulation_is_an_error(lab):
    with cosim.Simulation(lab, 1) as a:
        a.reset()
        b = cosim.Simulation(lab, 2)
        with pytest.raises(RuntimeError, match="another cosim Simulation is live"):
            b.reset()
        b.close()
    with cosim.Simulation(lab, 2) as c:  # after close, the next one may start
        c.step()


def test_closing_a_running_trial_ends_it_as_interrupted(lab):
    sim = cosim.Simulation(lab, 3)
    sim.step(10)
    sim.close()
    s = sim.summary()
    assert s["status"] == "interrupted" and s["steps"] == 10


def test_negative_seed_is_a_user_error(lab):
    with pytest.raises(cosim.UserError, match="seed"):
        cosim.Simulation(lab, -1)


def test_stage_times_cover_every_stage_and_observers_change_nothing(lab):
    timer = StageTimes()
    s = cosim.run_trial(lab, 7, observers=[timer])
    assert strip(s) == strip(cosim.run_trial(lab, 7))
    assert set(timer.seconds) == set(STAGES)
    assert all(timer.calls[g] > 0 and timer.seconds[g] > 0 for g in STAGES), timer.calls


PLANNERS_PY = '''
import numpy as np
import cosim


class FirstEdge(cosim.Planner):
    """Always the first out-edge: no belief needed."""
    uses_belief = False

    def plan(self, view):
        return self.net.out_edges(view.node)[:1]


class Boom(cosim.Planner):
    def plan(self, view):
        if view.t > 2.0:
            raise ZeroDivisionError("my planner divided by zero")
        return self.net.out_edges(view.node)[:1]


class Halve(cosim.FusionRule):
    """Fuse nothing, but record what arrived."""
    seen = []

    def fuse(self, bank, pmf, msgs):
        Halve.seen.append(int(msgs.delivered.sum()))
        return msgs.receivers
'''


@pytest.fixture
def plugin_dir(tmp_path):
    (tmp_path / "user_plugins.py").write_text(textwrap.dedent(PLANNERS_PY))
    yield tmp_path
    sys.modules.pop("user_plugins", None)


def _scenario(folder: Path, body: str) -> Path:
    path = folder / "sc.toml"
    path.write_text(textwrap.dedent(body))
    return path


def test_module_attr_planner_and_rule_from_the_scenario_folder(plugin_dir):
    path = _scenario(plugin_dir, '''
        [planner]
        kind = "user_plugins:FirstEdge"
        [comms]
        fusion = "user_plugins:Halve"
        radius_frac = 1.0
        [sim]
        max_time_s = 20.0
    ''')
    s = cosim.run_trial(cosim.load_scenario(path), 4)
    assert s["status"] in ("captured", "censored") and s["sim_time_s"] > 1.0
    assert all(a["fusions"] == 0 and a["resamples"] == 0 for a in s["agents"])  # no belief used: no filter
    # the UAVs flew the plug-in's paths at their speed (20 m/s) the whole trial, and no message went out
    assert all(a["distance_m"] == pytest.approx(20.0 * s["sim_time_s"], rel=0.01) for a in s["agents"])
    assert all(a["messages_sent"] == 0 for a in s["agents"])
    s2 = cosim.run_trial(cosim.load_scenario(path, ["planner.kind=mi"]), 4)
    import user_plugins

    assert user_plugins.Halve.seen and sum(a["fusions"] for a in s2["agents"]) > 0


def test_a_planner_that_raises_fails_the_trial_with_its_name(plugin_dir):
    path = _scenario(plugin_dir, '[planner]\nkind = "user_plugins:Boom"\n[sim]\nmax_time_s = 20.0\n')
    s = cosim.run_trial(cosim.load_scenario(path), 1)
    assert s["status"] == "failed"
    assert "user_plugins:Boom" in s["error"] and "ZeroDivisionError" in s["error"] and "UAV" in s["error"]
    with cosim.Simulation(cosim.load_scenario(None, ["sim.max_time_s=5"]), 1) as sim:  # SUMO is usable again
        after = sim.run()
    assert after["status"] in ("captured", "censored") and after["error"] is None
    assert after["steps"] == round(after["sim_time_s"] / 0.05) > 0


def test_registered_planner_and_fusion_none(lab):
    class Straight(cosim.Planner):
        uses_belief = True

        def plan(self, view):
            return self.net.out_edges(view.node)[-1:]

    PLANNERS.register("test_straight", Straight)
    try:
        s = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=20", "planner.kind=test_straight",
                                                       "comms.fusion=none", "comms.radius_frac=1.0"]), 5)
    finally:
        assert PLANNERS.unregister("test_straight") is Straight
    assert "test_straight" not in PLANNERS.names()
    assert s["status"] == "censored" and s["sim_time_s"] == 20.0
    # "none" still sends poses: every comms tick (4 Hz) one 32-byte header to the team mate, never a fusion
    assert [(a["messages_sent"], a["bytes_sent"], a["fusions"]) for a in s["agents"]] == [(80, 80 * 32, 0)] * 2
    assert sum(a["resamples"] for a in s["agents"]) > 0  # its planner uses a belief: the filters ran


@pytest.mark.parametrize("key, value, known", [("planner.kind", "nonesuch", "mi, eig, random, random_goal"),
                                               ("comms.fusion", "nonesuch", "hellinger, hellinger_joint, geometric"),
                                               ("planner.kind", "no_such_module:X", "cannot import")])
def test_unknown_component_names_are_exit_2_naming_the_key(key, value, known, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--set", f"{key}={value}", "--quiet"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert key in proc.stderr and known in proc.stderr and proc.stderr.count("\n") == 1


def test_old_fusion_names_are_aliases():
    assert cosim.load_scenario(None, ["comms.fusion=sequential"]).comms.fusion == "hellinger"
    assert cosim.load_scenario(None, ["comms.fusion=joint"]).comms.fusion == "hellinger_joint"
