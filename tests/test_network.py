"""Road-network arrays from real SUMO nets (netgenerate and netconvert)."""

import subprocess
import textwrap

import numpy as np
import pytest

from cosim.world.cache import sumo_binary
from cosim.common.errors import UserError
from cosim.world.network import load_network


def test_lab_grid_shape(lab_net):
    net = lab_net
    assert net.n_nodes == 25
    assert net.n_edges == 80  # 2 x 40 directed streets
    assert net.bbox[2] - net.bbox[0] == pytest.approx(123.2, abs=0.5)
    # junction-to-junction polylines: 30 m blocks (+ lane offset)
    assert np.all((net.length > 29.9) & (net.length < 31.0))
    for e in range(net.n_edges):
        succ = net.successors(e)
        assert len(succ) >= 1
        assert np.all(net.from_node[succ] == net.to_node[e])
    # polylines start and end at the junctions
    for e in range(net.n_edges):
        pl = net.polyline(e)
        np.testing.assert_allclose(pl[0], net.node_xy[net.from_node[e]])
        np.testing.assert_allclose(pl[-1], net.node_xy[net.to_node[e]])


def test_positions_interpolate_along_polylines(lab_net):
    net = lab_net
    e = np.arange(net.n_edges)
    p0 = net.positions(e, np.zeros(net.n_edges))
    p1 = net.positions(e, net.length)
    np.testing.assert_allclose(p0, net.node_xy[net.from_node], atol=1e-9)
    np.testing.assert_allclose(p1, net.node_xy[net.to_node], atol=1e-9)
    mid = net.positions(e, net.length / 2)
    # arc length from start to the midpoint equals half the length
    for k in range(0, net.n_edges, 7):
        s = net.locate(tuple(mid[k]), k)
        assert s == pytest.approx(net.length[k] / 2, abs=1e-6)


def test_nearest_node_is_the_first_of_the_junctions_by_distance(lab_net):
    """``nearest_node`` (a plan that hovers over a point decides at that junction) is ``nearest_nodes``' first, ties
    included: at a junction itself, at the middle of every street (two junctions equally far: the lower index, as
    the stable sort gives), at the centre of every block (four) and at points of the grid's bounding box."""
    net = lab_net
    a, b = net.node_xy[net.from_node], net.node_xy[net.to_node]
    x0, y0, x1, y1 = net.bbox
    pts = [*net.node_xy, *(a + b) / 2, *np.stack(np.meshgrid(np.linspace(x0, x1, 9), np.linspace(y0, y1, 9)), -1).reshape(-1, 2)]
    ties = 0
    for p in pts:
        order = net.nearest_nodes(p)
        assert net.nearest_node(p) == int(order[0]), p
        d = np.hypot(*(net.node_xy[order[:2]] - p).T)
        ties += bool(d[0] == d[1])
    assert ties > 0  # some points lie exactly halfway: the tie rule was tested


def test_geo_anchor(lab_net):
    from cosim.world.cache import BUILTIN_GRIDS

    lon, lat = lab_net.xy_to_lonlat(0.0, 0.0)
    assert (float(lon), float(lat)) == pytest.approx(BUILTIN_GRIDS["lab_grid"].anchor_lonlat, abs=1e-9)
    x, y = lab_net.lonlat_to_xy(*lab_net.xy_to_lonlat(100.0, 50.0))
    assert abs(x - 100.0) < 0.01 and abs(y - 50.0) < 0.01


def _netconvert(tmp_path, nodes, edges):
    nod = tmp_path / "n.nod.xml"
    edg = tmp_path / "n.edg.xml"
    nod.write_text(textwrap.dedent(nodes))
    edg.write_text(textwrap.dedent(edges))
    out = tmp_path / "n.net.xml"
    subprocess.run([sumo_binary("netconvert"), "-n", str(nod), "-e", str(edg), "-o", str(out)],
                   check=True, capture_output=True)
    return out


def test_dead_end_and_disconnected_pieces_are_dropped(tmp_path):
    """Only the largest strongly connected part survives: a one-way dead end and an island go."""
    net_file = _netconvert(tmp_path, """
        <nodes>
          <node id="a" x="0" y="0"/><node id="b" x="100" y="0"/>
          <node id="c" x="100" y="100"/><node id="d" x="0" y="100"/>
          <node id="dead" x="200" y="0"/>
          <node id="i1" x="500" y="500"/><node id="i2" x="600" y="500"/>
        </nodes>""", """
        <edges>
          <edge id="ab" from="a" to="b"/><edge id="bc" from="b" to="c"/>
          <edge id="cd" from="c" to="d"/><edge id="da" from="d" to="a"/>
          <edge id="b_dead" from="b" to="dead"/>
          <edge id="i12" from="i1" to="i2"/><edge id="i21" from="i2" to="i1"/>
        </edges>""")
    net = load_network(net_file)
    assert sorted(net.edge_ids) == ["ab", "bc", "cd", "da"]
    assert net.dropped_edges == 3
    assert all(len(net.successors(e)) >= 1 for e in range(net.n_edges))


def test_one_way_never_reversed(tmp_path):
    net_file = _netconvert(tmp_path, """
        <nodes>
          <node id="a" x="0" y="0"/><node id="b" x="100" y="0"/><node id="c" x="100" y="100"/>
        </nodes>""", """
        <edges>
          <edge id="ab" from="a" to="b"/><edge id="bc" from="b" to="c"/><edge id="ca" from="c" to="a"/>
        </edges>""")
    net = load_network(net_file)
    for e in range(net.n_edges):
        for s in net.successors(e):
            assert net.from_node[s] == net.to_node[e]
            assert net.to_node[s] != net.from_node[e]  # no way back along a one-way street


@pytest.mark.parametrize("content", ["", "<net><edge id='x'", "<html><body>nope</body></html>"])
def test_bad_network_files(tmp_path, content):
    p = tmp_path / "bad.net.xml"
    p.write_text(content)
    with pytest.raises(UserError) as exc:
        load_network(p)
    assert "bad.net.xml" in str(exc.value)


def test_missing_network_file(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_network(tmp_path / "nope.net.xml")


def test_edges_near_matches_brute_force(lab_net):
    rng = np.random.default_rng(4)
    pts = rng.random((30, 2)) * 140 - 10
    for radius in (2.0, 5.0, 12.0):
        got = lab_net.edges_near(pts, radius)
        want = np.zeros(lab_net.n_edges, dtype=bool)
        for e in range(lab_net.n_edges):
            pl = lab_net.polyline(e)
            for p in pts:
                for a, b in zip(pl[:-1], pl[1:]):
                    ab = b - a
                    t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1)
                    if np.hypot(*(a + t * ab - p)) < radius:
                        want[e] = True
        assert (got == want).all()
        assert got.any()


def test_network_without_passenger_edges(tmp_path):
    net_file = _netconvert(tmp_path, """
        <nodes><node id="a" x="0" y="0"/><node id="b" x="100" y="0"/></nodes>""", """
        <edges>
          <edge id="ab" from="a" to="b" allow="pedestrian"/><edge id="ba" from="b" to="a" allow="pedestrian"/>
        </edges>""")
    with pytest.raises(UserError, match="no edges that passenger cars may use"):
        load_network(net_file)


def test_network_without_strongly_connected_part(tmp_path):
    net_file = _netconvert(tmp_path, """
        <nodes><node id="a" x="0" y="0"/><node id="b" x="100" y="0"/><node id="c" x="200" y="0"/></nodes>""", """
        <edges><edge id="ab" from="a" to="b"/><edge id="bc" from="b" to="c"/></edges>""")
    with pytest.raises(UserError, match="strongly connected"):
        load_network(net_file)


def test_edges_near_through_the_segment_grid_is_the_exact_test(lab_net):
    """κ's range query looks segments up in a grid; it must mark exactly the edges a scan of every
    segment marks (points inside, on and outside the net; radii below and above the cell size)."""
    net = lab_net
    a, ab, l2s, seg_edge = net._segments
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = net.bbox
    for _ in range(200):
        xy = np.c_[rng.uniform(x0 - 40, x1 + 40, 4), rng.uniform(y0 - 40, y1 + 40, 4)]
        r = float(rng.choice([0.3, 5.0, 25.0, 60.0]))
        want = np.zeros(net.n_edges, bool)
        for p in xy:
            t = np.clip(np.einsum("ij,ij->i", p - a, ab) / l2s, 0.0, 1.0)
            want[seg_edge[((a + t[:, None] * ab - p) ** 2).sum(axis=1) < r * r]] = True
        assert (net.edges_near(xy, r) == want).all()
    assert not net.edges_near(np.zeros((0, 2)), 5.0).any()


def test_shortest_path_matches_networkx_and_takes_the_shorter_of_parallel_edges(lab_net, tmp_path):
    """On the lab grid, from four junctions to every junction: a chain from the one to the other whose length is
    networkx's shortest path length (Dijkstra on ``digraph()``). On a hand-made net where two roads join the
    same junctions (a straight one and a detour), the path takes the straight one, and the lengths agree."""
    import networkx as nx

    def check(net, sources):
        g = net.digraph()
        for a in sources:
            ref = nx.single_source_dijkstra_path_length(g, a, weight="length")
            lengths = net.shortest_path_lengths(a)
            for b in range(net.n_nodes):
                path = net.shortest_path(a, b)
                assert path.dtype == np.int32
                if a == b:
                    assert path.size == 0
                    continue
                assert net.from_node[path[0]] == a and net.to_node[path[-1]] == b
                assert (net.to_node[path[:-1]] == net.from_node[path[1:]]).all()
                assert net.length[path].sum() == pytest.approx(ref[b], abs=1e-6)
                assert lengths[b] == pytest.approx(ref[b], abs=1e-6)

    check(lab_net, [0, 7, lab_net.n_nodes // 2, lab_net.n_nodes - 1])
    nodes = {"A": (0, 0), "B": (200, 0), "C": (200, 200)}
    (tmp_path / "n.nod.xml").write_text("<nodes>\n" + "".join(
        f'  <node id="{n}" x="{x}" y="{y}"/>\n' for n, (x, y) in nodes.items()) + "</nodes>\n")
    edges = [("straight", "A", "B", ""), ("detour", "A", "B", ' shape="0,0 100,-80 200,0"'), ("ba", "B", "A", ""),
             ("bc", "B", "C", ""), ("cb", "C", "B", ""), ("ca", "C", "A", "")]
    (tmp_path / "n.edg.xml").write_text("<edges>\n" + "".join(
        f'  <edge id="{e}" from="{a}" to="{b}" numLanes="1" speed="13.9"{extra}/>\n' for e, a, b, extra in edges)
        + "</edges>\n")
    out = tmp_path / "par.net.xml"
    subprocess.run([sumo_binary("netconvert"), "-n", str(tmp_path / "n.nod.xml"), "-e", str(tmp_path / "n.edg.xml"),
                    "-o", str(out)], check=True, capture_output=True)
    net = load_network(out)
    A, C = net.from_node[net.index["straight"]], net.to_node[net.index["bc"]]
    assert net.from_node[net.index["detour"]] == A and net.to_node[net.index["detour"]] == net.to_node[net.index["straight"]]
    assert net.length[net.index["detour"]] > net.length[net.index["straight"]] + 10
    assert [net.edge_ids[e] for e in net.shortest_path(A, C)] == ["straight", "bc"]
    check(net, range(net.n_nodes))
    for bad in (-1, net.n_nodes, 1.5, True):
        with pytest.raises(ValueError, match="not a junction"):
            net.shortest_path(bad, 0)
