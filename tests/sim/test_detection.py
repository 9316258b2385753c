"""The detection kernel against a slow, obvious reference on random scenes."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hamron.sim import detection as det
from hamron.sim.detection import detect, node_entity_table, robot_node_index
from hamron.sim.observation import node_dim, node_trajectory


def reference(rp, rv, ryaw, rr, ract, hp, hr, seen_pos, seen, dt, fov, rng_, horizon, r_c, intr_d):
    E, R = rp.shape[:2]
    H = hp.shape[1]
    N = R + H
    nodes = np.zeros((E, R, N, node_dim(horizon)))
    mask = np.zeros((E, R, N), bool)
    r_pred = np.zeros((E, R))
    intr = np.zeros((E, R), bool)
    intr_pred = np.zeros((E, R), bool)  # inside a visible human's k-th predicted disc, k >= 1
    new_seen_pos, new_seen = seen_pos.copy(), seen.copy()
    kind_tab, idx_tab = node_entity_table(R, H)
    for e in range(E):
        for i in range(R):
            if not ract[e, i]:
                new_seen[e, i] = False
                continue
            c, s = math.cos(ryaw[e, i]), math.sin(ryaw[e, i])
            rot = np.array([[c, s], [-s, c]])  # world -> robot frame
            nodes[e, i, 0, 0] = 1
            nodes[e, i, 0, 3] = rr[e, i]
            for k in range(horizon + 1):
                nodes[e, i, 0, 4 + 2 * k : 6 + 2 * k] = rot @ rv[e, i] * k * dt
            mask[e, i, 0] = True
            for h in range(H):
                if np.linalg.norm(hp[e, h] - rp[e, i]) - rr[e, i] - hr[e, h] < intr_d:
                    intr[e, i] = True
            for n in range(1, N):
                kind, j = kind_tab[i, n], idx_tab[i, n]
                q, rj, ok = (rp[e, j], rr[e, j], ract[e, j]) if kind == 1 else (hp[e, j], hr[e, j], True)
                rel = rot @ (q - rp[e, i])
                vis = (
                    ok
                    and np.linalg.norm(rel) <= rng_
                    and (fov >= 2 * math.pi - 1e-9 or abs(math.atan2(rel[1], rel[0])) <= fov / 2)
                )
                if vis:
                    v = (q - seen_pos[e, i, n]) / dt if seen[e, i, n] else np.zeros(2)
                    mask[e, i, n] = True
                    nodes[e, i, n, kind] = 1
                    nodes[e, i, n, 3] = rj
                    for k in range(horizon + 1):
                        p = rot @ (q + v * k * dt - rp[e, i])
                        nodes[e, i, n, 4 + 2 * k : 6 + 2 * k] = p
                        if k >= 1 and np.linalg.norm(p) < rr[e, i] + rj:
                            r_pred[e, i] = min(r_pred[e, i], r_c / 2**k)
                            intr_pred[e, i] |= kind == 2
                    new_seen_pos[e, i, n] = q
                new_seen[e, i, n] = vis
    return nodes, mask, r_pred, intr, new_seen_pos, new_seen, intr_pred


def params(fov, det_range):
    return det.DetectionParams(
        dt=0.25, fov=float(fov), max_range=float(det_range), horizon=5, r_collision=-1.0, intrusion_distance=0.25
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    E=st.integers(1, 3),
    R=st.integers(1, 4),
    H=st.integers(0, 6),
    fov_deg=st.sampled_from([90.0, 230.0, 360.0]),
    det_range=st.floats(1.0, 8.0),
)
def test_detect_matches_reference(seed, E, R, H, fov_deg, det_range):
    g = np.random.default_rng(seed)
    N = R + H
    rp = g.uniform(-5, 5, (E, R, 2))
    rv = g.uniform(-1, 1, (E, R, 2))
    ryaw = g.uniform(-np.pi, np.pi, (E, R))
    rr = g.uniform(0.2, 0.4, (E, R))
    ract = g.random((E, R)) < 0.8
    hp = g.uniform(-5, 5, (E, H, 2))
    hr = g.uniform(0.2, 0.4, (E, H))
    seen_pos = g.uniform(-5, 5, (E, R, N, 2))
    seen = g.random((E, R, N)) < 0.7
    # Put some humans right next to robots so that r_pred and intrusion fire, and a robot next to
    # robot 0 so that r_pred fires for a robot's prediction (which the predicted intrusion ignores).
    if H and R:
        hp[:, 0] = rp[:, 0] + g.uniform(-0.8, 0.8, (E, 2))
        seen_pos[:, 0, R] = hp[:, 0] + g.uniform(-0.3, 0.3, (E, 2))
    if R > 1:
        rp[:, 1] = rp[:, 0] + g.uniform(-0.8, 0.8, (E, 2))
        seen_pos[:, 0, 1] = rp[:, 1] + g.uniform(-0.3, 0.3, (E, 2))
    args = (rp, rv, ryaw, rr, ract, hp, hr)
    fov = np.deg2rad(fov_deg)
    ref = reference(*args, seen_pos, seen, 0.25, fov, det_range, 5, -1.0, 0.25)
    sp, sn = seen_pos.copy(), seen.copy()
    nodes = np.empty((E, R, N, node_dim(5)), np.float32)
    mask = np.empty((E, R, N), bool)
    r_pred = np.empty((E, R))
    intr = np.empty((E, R), bool)
    intr_pred = np.empty((E, R), bool)
    detect(
        det.DetectionRobots(pos=rp, vel=rv, yaw=ryaw, radius=rr, active=ract),
        det.DetectionHumans(pos=hp, radius=hr),
        det.Tracks(seen_pos=sp, seen=sn),
        params(fov, det_range),
        det.Detections(nodes=nodes, mask=mask, r_pred=r_pred, intruding=intr, intruding_pred=intr_pred),
    )
    np.testing.assert_allclose(nodes, ref[0], atol=1e-5)  # float32 output
    np.testing.assert_array_equal(mask, ref[1])
    np.testing.assert_allclose(r_pred, ref[2], atol=1e-12)
    np.testing.assert_array_equal(intr, ref[3])
    np.testing.assert_array_equal(intr_pred, ref[6])
    np.testing.assert_array_equal(sn, ref[5])
    np.testing.assert_allclose(sp[sn], ref[4][sn], atol=1e-12)


def test_node_tables():
    kind, index = node_entity_table(3, 2)
    assert kind[1].tolist() == [0, 1, 1, 2, 2] and index[1].tolist() == [1, 0, 2, 0, 1]
    rn = robot_node_index(3)
    assert rn[1].tolist() == [1, -1, 2] and rn[0].tolist() == [-1, 1, 2]


def test_constant_velocity_prediction_in_robot_frame():
    # Robot at origin facing +y; a human 2 m ahead (world (0, 2)) walking +x at 1 m/s.
    robots = det.DetectionRobots(
        pos=np.zeros((1, 1, 2)),
        vel=np.zeros((1, 1, 2)),
        yaw=np.full((1, 1), np.pi / 2),
        radius=np.full((1, 1), 0.3),
        active=np.ones((1, 1), bool),
    )
    hp = np.array([[[0.0, 2.0]]])
    seen_pos = np.array([[[[0, 0], [-0.25, 2.0]]]], float)
    seen = np.array([[[False, True]]])
    nodes = np.empty((1, 1, 2, node_dim(5)), np.float32)
    out = det.Detections(
        nodes=nodes,
        mask=np.empty((1, 1, 2), bool),
        r_pred=np.empty((1, 1)),
        intruding=np.empty((1, 1), bool),
        intruding_pred=np.empty((1, 1), bool),
    )
    detect(
        robots,
        det.DetectionHumans(pos=hp, radius=np.full((1, 1), 0.3)),
        det.Tracks(seen_pos=seen_pos, seen=seen),
        params(2 * np.pi, 6.0),
        out,
    )
    traj = node_trajectory(nodes)[0, 0, 1]  # [6, 2]
    # Robot frame: x forward (+y world), y left (-x world): the human is at (2, 0) moving to -y.
    expect = np.array([[2.0, -0.25 * k] for k in range(6)])
    np.testing.assert_allclose(traj, expect, atol=1e-6)
    assert nodes[0, 0, 1, 2] == 1.0  # type label: human


def one_robot(yaw: float = 0.0):
    """A standing robot of radius 0.3 at the origin, heading ``yaw``."""
    return det.DetectionRobots(
        pos=np.zeros((1, 1, 2)),
        vel=np.zeros((1, 1, 2)),
        yaw=np.full((1, 1), yaw),
        radius=np.full((1, 1), 0.3),
        active=np.ones((1, 1), bool),
    )


def detect_once(robots, hp, seen_pos, fov_deg=360.0):
    """``detect`` on one environment whose robots saw every node at ``seen_pos`` before;
    returns (r_pred, intruding, intruding_pred, mask) of the first robot."""
    R, H = robots.pos.shape[1], hp.shape[1]
    nodes = np.empty((1, R, R + H, node_dim(5)), np.float32)
    out = det.Detections(
        nodes=nodes,
        mask=np.empty((1, R, R + H), bool),
        r_pred=np.empty((1, R)),
        intruding=np.empty((1, R), bool),
        intruding_pred=np.empty((1, R), bool),
    )
    tracks = det.Tracks(seen_pos=seen_pos.copy(), seen=np.ones((1, R, R + H), bool))
    detect(
        robots, det.DetectionHumans(pos=hp, radius=np.full((1, H), 0.3)), tracks, params(np.deg2rad(fov_deg), 6.0), out
    )
    return out.r_pred[0, 0], out.intruding[0, 0], out.intruding_pred[0, 0], out.mask[0, 0]


def test_predicted_intrusion_is_the_overlap_with_a_visible_humans_predicted_disc():
    # A human 1.0 m ahead (surface gap 0.4 m: no intrusion by distance) seen 0.25 m further out
    # at the previous step: walking at the robot at 1 m/s. Predicted centres 0.75 m (k = 1) and
    # 0.5 m (k = 2) away: the second predicted disc overlaps the robot's (0.5 < 0.3 + 0.3).
    hp = np.array([[[1.0, 0.0]]])
    seen_pos = np.array([[[[0.0, 0.0], [1.25, 0.0]]]])
    r_pred, intruding, intruding_pred, mask = detect_once(one_robot(), hp, seen_pos)
    assert mask[1] and r_pred == pytest.approx(-1.0 / 2**2)  # nearest overlapping k = 2
    assert intruding_pred and not intruding
    # Standing still (seen where it is now), the same human predicts no overlap.
    _, _, intruding_pred, _ = detect_once(one_robot(), hp, np.array([[[[0.0, 0.0], [1.0, 0.0]]]]))
    assert not intruding_pred
    # Behind a robot whose FoV2 is 90 degrees, the human is not detected: no penalty, no
    # predicted intrusion, though the geometry is the same.
    r_pred, _, intruding_pred, mask = detect_once(one_robot(yaw=np.pi), hp, seen_pos, fov_deg=90.0)
    assert not mask[1] and r_pred == 0.0 and not intruding_pred


def test_another_robots_predicted_disc_is_no_predicted_intrusion():
    # The same approach by a robot instead of a human: r_pred fires, the predicted intrusion not.
    robots = det.DetectionRobots(
        pos=np.array([[[0.0, 0.0], [1.0, 0.0]]]),
        vel=np.zeros((1, 2, 2)),
        yaw=np.zeros((1, 2)),
        radius=np.full((1, 2), 0.3),
        active=np.ones((1, 2), bool),
    )
    seen_pos = np.array([[[[0.0, 0.0], [1.25, 0.0]], [[0.0, 0.0], [0.0, 0.0]]]])
    r_pred, intruding, intruding_pred, mask = detect_once(robots, np.zeros((1, 0, 2)), seen_pos)
    assert mask[1] and r_pred == pytest.approx(-1.0 / 2**2)
    assert not intruding_pred and not intruding
