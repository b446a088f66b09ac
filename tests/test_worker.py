"""The belief worker (cosim.belief.worker): a small team's filters and Hellinger fusion on a second thread,
overlapped with the loop, give the trial of one thread bit for bit, whatever reads the beliefs in between."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import cosim
from cosim.belief.particles import ParticleBank
from cosim.belief import worker
from cosim.belief.worker import BeliefWorker


def strip(s: dict) -> dict:
    return {k: v for k, v in s.items() if k != "timing"}


def belief_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "cosim-belief" and t.is_alive()]


def released() -> bool:
    """No worker holds the process's belief thread (one thread, reused by trial after trial)."""
    return len(belief_threads()) <= 1 and (worker._SERVER is None or worker._SERVER.slot is None)


@pytest.mark.parametrize("joint", [False, True])
def test_worker_frames_and_fusion_equal_the_banks_own_calls(lab_net, joint):
    """post_frame + post_fuse + wait: the frame's pmfs, the pmfs after fusion, who got anything and every
    particle equal ParticleBank.frame then fuse_inboxes on the frame's float32 pmfs (as the radio carries
    them), frame after frame, with some receivers hearing nobody; close() releases the thread, which the
    next worker reuses."""
    def bank():
        return ParticleBank(lab_net, 3, 500, max_speed_mps=15.0, refresh_prob=0.01, rng=np.random.default_rng(7))

    a, b = bank(), bank()
    w = BeliefWorker(b, 0.25, True, joint)
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(lab_net.bbox[:2], dtype=float), np.asarray(lab_net.bbox[2:], dtype=float)
    for f in range(30):
        xy = lo + rng.random((3, 2)) * (hi - lo)
        yaw, lk = rng.random(3) * 6.0, (rng.random(3), rng.random(3))
        delivered = rng.random((3, 3)) < 0.5
        np.fill_diagonal(delivered, False)
        h = a.frame(0.25, lk, xy, yaw, 40.0, 30.0)
        pre = h.copy()
        got = a.fuse_inboxes(h, pre.astype(np.float32), delivered, joint=joint)
        w.post_frame(lk, xy, yaw, 40.0, 30.0, None)
        w.post_fuse(delivered)
        w.wait()
        np.testing.assert_array_equal(w.hist_pre, pre)
        np.testing.assert_array_equal(w.hist, h)
        np.testing.assert_array_equal(w.got, got)
    for k in ("edge", "s", "v", "w", "resamples", "collapses"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert worker._SERVER.slot is not None
    w.close()
    assert w._ctrl[worker.STATE] == worker.STOPPED and released()
    again = BeliefWorker(bank(), 0.25, True, joint)
    again.post_frame(lk, xy, yaw, 40.0, 30.0, None)
    again.wait()
    assert len(belief_threads()) == 1
    again.close()
    assert released()
    with pytest.raises(RuntimeError, match="post a frame first"):
        BeliefWorker(b, 0.25, True).post_fuse(np.zeros((3, 3), dtype=bool))


# (count, overrides, worker on two threads): Hellinger fused on the worker, at full and partial range, the
# joint rule, a comms rate below the camera's, plans in the messages, radio loss (drawn when the tick is
# posted), the channel rule (its news from the worker's frame histogram; at 20 % the links differ); without it
# (no kernel: the rows split): another rule
CASES = [(3, ["comms.fusion=hellinger", "comms.radius_frac=1.0"], True),
         (4, ["comms.fusion=channel", "comms.radius_frac=1.0"], True),
         (4, ["comms.fusion=channel", "comms.radius_frac=0.2"], True),
         (4, ["comms.fusion=hellinger", "comms.radius_frac=0.2"], True),
         (4, ["comms.fusion=hellinger_joint", "comms.radius_frac=1.0", "comms.rate_hz=1.0"], True),
         (3, ["comms.fusion=geometric", "comms.radius_frac=1.0"], False),
         (3, ["planner.coordinate=true", "planner.kind=eig", "comms.radius_frac=1.0"], True),
         (3, ["comms.loss_prob=0.2", "comms.radius_frac=1.0"], True)]


def test_trials_with_the_belief_worker_are_the_trials_on_one_thread(monkeypatch):
    """Whole trials on two threads and on one: the same summaries, with the worker (the Hellinger rules, on
    any radio) and without it (the kernels' rows split over the threads); each trial releases the worker's
    thread. COSIM_WORKER=1 keeps the worker whatever else runs on the machine."""
    monkeypatch.setenv("COSIM_WORKER", "1")
    for count, over, fused_there in CASES:
        sc = cosim.load_scenario(None, [f"agents.count={count}", "sim.max_time_s=25", *over])
        out = []
        for n in ("1", "2"):
            monkeypatch.setenv("COSIM_THREADS", n)
            with cosim.Simulation(sc, 3) as sim:
                sim.reset()
                assert sim.parts.backend.on_worker == (n == "2" and fused_there)
                assert sim.parts.backend.mode == ("serial" if n == "1" else "worker" if fused_there else "rows")
                out.append(strip(sim.run()))
            assert released()
        assert out[0] == out[1], over
        assert sum(a["fusions"] for a in out[0]["agents"]) > 20, over  # fusion did run


def test_stepping_with_the_belief_worker_shows_the_beliefs_of_one_thread(monkeypatch):
    """Stepped tick by tick, the pmfs and particles read between steps are those of a one-thread trial at
    the same tick: the loop waits for the worker before it hands back."""
    sc = cosim.load_scenario(None, ["agents.count=3", "comms.radius_frac=1.0", "sim.max_time_s=12"])
    monkeypatch.setenv("COSIM_WORKER", "1")
    seen = {}
    for n in ("1", "2"):
        monkeypatch.setenv("COSIM_THREADS", n)
        rows = []
        with cosim.Simulation(sc, 5) as sim:
            while sim.step(1):
                st = sim.state
                rows.append((st.pmf.copy(), st.particles.w.copy()))
            seen[n] = (rows, strip(sim.summary()))
    assert seen["1"][1] == seen["2"][1]
    assert len(seen["1"][0]) == len(seen["2"][0]) > 20
    for (p1, w1), (p2, w2) in zip(seen["1"][0], seen["2"][0]):
        np.testing.assert_array_equal(p1, p2)
        np.testing.assert_array_equal(w1, w2)


def test_ctrl_c_during_a_trial_on_the_worker_ends_it_as_interrupted(monkeypatch):
    """Ctrl-C lands while the worker runs a frame or the loop waits for it: the trial ends as "interrupted"
    at its next event, its summary complete, the worker's thread released, and the next trial runs."""
    import os
    import signal

    monkeypatch.setenv("COSIM_THREADS", "2")
    monkeypatch.setenv("COSIM_WORKER", "1")
    sc = cosim.load_scenario(None, ["sim.max_time_s=36000", "camera.enabled=false", "comms.radius_frac=1.0",
                                    "agents.count=3"])  # never captured
    with cosim.Runner() as runner:
        for k in range(5):
            with cosim.Simulation(sc, 60 + k, runner=runner, trial_timeout_s=60.0) as sim:
                sim.reset()
                assert sim.parts.backend.on_worker
                timer = threading.Timer(0.2 + 0.031 * k, os.kill, (os.getpid(), signal.SIGINT))
                timer.start()
                try:
                    s = sim.run()
                finally:
                    timer.cancel()
            assert s["status"] == "interrupted" and 0 < s["sim_time_s"] < 36000, s["status"]
            assert released()
        assert strip(cosim.run_trial(cosim.load_scenario(None, ["agents.count=3", "sim.max_time_s=5"]), 1,
                                     runner=runner))["status"] in ("captured", "censored")


def test_the_thread_choice_is_a_function_of_its_inputs():
    """Where a team's kernels run (issue 28): one thread whenever fewer than MIN_FREE_CORES cores are free beside
    the loop (unless COSIM_WORKER=1), the worker for a team with a rule kernel up to WORKER_MAX_UAVS, rows split
    otherwise; a stage timer never gets the worker; one thread is always serial."""
    from cosim.belief.backend import MIN_FREE_CORES, choose_mode
    from cosim.belief.particles import FOLD
    from cosim.belief.worker import WORKER_MAX_UAVS

    free, busy = 1.0, MIN_FREE_CORES - 0.01
    assert choose_mode(4, 1, FOLD, free) == "serial"
    assert choose_mode(4, 2, FOLD, free) == "worker"
    assert choose_mode(4, 2, FOLD, float("inf")) == "worker"  # unmeasured: trust the cores
    assert choose_mode(4, 2, FOLD, busy) == "serial"  # another process holds the second core
    assert choose_mode(4, 2, FOLD, busy, worker="on") == "worker"  # COSIM_WORKER=1 whatever the load
    assert choose_mode(4, 2, FOLD, free, worker="off") == "rows"
    assert choose_mode(4, 2, None, free) == "rows"  # the rule's comms tick runs in Python
    assert choose_mode(WORKER_MAX_UAVS, 2, FOLD, free) == "worker"
    assert choose_mode(WORKER_MAX_UAVS + 1, 2, FOLD, free) == "rows"
    assert choose_mode(4, 2, FOLD, free, timed=True) == "rows"  # stages must not overlap
    assert choose_mode(1, 2, None, free) == "serial"

