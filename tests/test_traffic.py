"""The SUMO target: valid successor chains, uniform turns, one libsumo per process."""

import numpy as np
import pytest
from scipy import stats

from cosim.world.traffic import Traffic


@pytest.fixture(scope="module")
def drive(lab_net):
    """Drive the target for 2 simulated hours of SUMO on the lab grid."""
    tr = Traffic(lab_net, 0.1)
    tr.keep_sequence = True
    tr.start(seed=11, rng=np.random.default_rng(11), max_speed_mps=8.0)
    poses = []
    for k in range(72_000):
        p = tr.step()
        if k % 50 == 0:
            poses.append(p)
    seq = list(tr.edge_sequence)
    reins = tr.reinsertions
    tr.close()
    return seq, poses, reins


def test_target_follows_successor_chain(drive, lab_net):
    seq, poses, reins = drive
    assert len(seq) > 1500
    assert reins == 0  # never removed or teleported
    for a, b in zip(seq, seq[1:]):
        assert b in lab_net.successors(a), (lab_net.edge_ids[a], lab_net.edge_ids[b])
    for p in poses:
        assert 0 <= p.edge < lab_net.n_edges
        assert 0.0 <= p.s <= lab_net.length[p.edge] + 1e-9
        assert p.speed <= 8.0 + 1e-6
        # the pose is on (or, crossing a junction, near) its true edge
        d = np.min(np.hypot(*(lab_net.polyline(p.edge) - [p.x, p.y]).T))
        assert d < 12.0


def test_turns_are_uniform(drive, lab_net):
    """Pooled chi-square over junction choices: each successor equally likely."""
    seq, _, _ = drive
    chi2 = 0.0
    dof = 0
    for e in range(lab_net.n_edges):
        succ = lab_net.successors(e).tolist()
        nxt = [b for a, b in zip(seq, seq[1:]) if a == e]
        if len(succ) < 2 or len(nxt) < 10:
            continue
        counts = np.array([nxt.count(s) for s in succ])
        exp = len(nxt) / len(succ)
        chi2 += ((counts - exp) ** 2 / exp).sum()
        dof += len(succ) - 1
    assert dof > 100
    assert stats.chi2.sf(chi2, dof) > 0.001


def test_one_simulation_per_process(lab_net):
    a = Traffic(lab_net, 0.05)
    b = Traffic(lab_net, 0.05)
    try:
        a.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)
        with pytest.raises(RuntimeError, match="already running"):
            b.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)
        # reusing the running one reloads SUMO
        p = a.reset(seed=2, rng=np.random.default_rng(2), max_speed_mps=5.0)
        assert a.time_s == pytest.approx(0.05)
        assert 0 <= p.edge < lab_net.n_edges
    finally:
        a.close()
        b.close()
    b.start(seed=1, rng=np.random.default_rng(1), max_speed_mps=5.0)  # after close, a new one may start
    b.close()


def test_same_seed_same_drive(lab_net):
    runs = []
    for _ in range(2):
        with Traffic(lab_net, 0.05) as tr:
            tr.start(seed=5, rng=np.random.default_rng(5), max_speed_mps=8.0)
            runs.append([(p.x, p.y, p.edge) for p in (tr.step() for _ in range(3000))])
    assert runs[0] == runs[1]


def test_looking_without_upkeep_changes_nothing(lab_net):
    """Pose reads with upkeep=False (the recorder's extra looks) leave SUMO and the turns as they were."""
    def drive(extra_looks):
        with Traffic(lab_net, 0.05) as tr:
            tr.lookahead_s = 0.25
            tr.start(seed=3, rng=np.random.default_rng(3), max_speed_mps=8.0)
            tr.keep_sequence = True
            poses = []
            new_edge_looks = 0
            for _ in range(400):
                if extra_looks:
                    turns, last = tr.turns, poses[-1][2] if poses else -1
                    for _ in range(4):
                        look = tr.advance(1, upkeep=False)
                        new_edge_looks += look.edge != last
                    assert tr.turns == turns  # a look draws no turn, even on a new edge
                    p = tr.advance(1)
                else:
                    p = tr.advance(5)
                poses.append((p.x, p.y, p.edge))
            return poses, list(tr.edge_sequence), tr.turns, new_edge_looks > 0 or not extra_looks

    plain, looked = drive(False), drive(True)
    assert looked[3]  # some looks saw the car on an edge the last upkeep had not seen
    assert plain[:3] == looked[:3]
    with Traffic(lab_net, 0.05) as tr:
        tr.lookahead_s = 0.25
        tr.start(seed=3, rng=np.random.default_rng(3), max_speed_mps=8.0)
        with pytest.raises(ValueError, match="lookahead"):
            tr.advance(6)  # more than the route is sized for
