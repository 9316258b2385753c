"""ORCA core: velocity-obstacle half-planes and the 2D / 3D linear programs, compiled with numba.

Written from the math of van den Berg, Guy, Lin and Manocha (2011), "Reciprocal n-body collision
avoidance". All vectors are 2D, in the ego robot's frame (m, m/s).

Half-planes. A constraint ``k`` is a point ``q[k]`` and a unit normal ``n[k]``; the permitted
velocities are ``{v : (v - q[k]) . n[k] >= 0}``. Its *violation* at ``v`` is
``delta_k(v) = (q[k] - v) . n[k]`` (positive outside).

ORCA half-plane. For ego A and neighbour B with relative position ``p = p_B - p_A``, combined
radius ``r`` and relative velocity ``w = v_A - v_B``, the truncated velocity obstacle
``VO^tau = {v : exists t in [0, tau], t v in D(p, r)}`` is a cone with apex 0 tangent to
``D(p, r)``, cut off by the disc ``D(p / tau, r / tau)``. ``u`` is the smallest change of ``w``
that reaches its boundary and ``n`` the boundary's outward normal there; A takes the share
``resp`` of the avoidance: ``ORCA = {v : (v - (v_A + resp u)) . n >= 0}``. When A and B already
overlap the cone is replaced by the disc ``D(p / dt, r / dt)`` (separate within one step).

Linear programs. ``lp2`` finds the velocity in the disc ``|v| <= vmax`` closest to ``v_pref``
inside every half-plane (incremental algorithm: when a new constraint cuts the current optimum
off, the new optimum lies on its line, a 1D problem over the earlier constraints). If that set is
empty, ``lp3`` minimises the largest violation ``max_k delta_k(v)`` over the disc (the paper's
3D program in ``(v, d)``, solved incrementally by projecting onto each binding plane). The first
``n_hard`` constraints (static obstacles) are kept hard in ``lp3`` when they are feasible alone.

The policy kernel (``orca_batch``) adds three things of ours to the paper's method, each for a
failure seen in our closed-loop runs at dt = 0.25 s: (1) while the agents' half-planes leave no
velocity, their horizon is halved (down to a minimum) before the least-violation fallback, so
near-term contacts are avoided first; (2) when a constraint binds, the preferred velocity is
turned clockwise (more the more blocked the robot is), which breaks the mirror symmetry that
stalls symmetric scenes (robots on a circle) into a common roundabout; (3) static obstacles are
the robot's own LiDAR hits, thinned along each surface, with a shorter horizon.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_EPS = 1e-9


@njit(cache=True)
def _lp1(q, n, k, vmax, ox, oy, direction):
    """Optimum on the line of constraint ``k`` subject to constraints ``0..k-1`` and the disc.

    ``direction``: maximise ``v . (ox, oy)`` (unit vector); otherwise the point closest to
    ``(ox, oy)``. Returns ``(ok, vx, vy)``.
    """
    qx, qy = q[k, 0], q[k, 1]
    dx, dy = -n[k, 1], n[k, 0]  # line direction; points are q + t d
    # |q + t d|^2 <= vmax^2  ->  t in [-b - s, -b + s]
    b = qx * dx + qy * dy
    disc = b * b - (qx * qx + qy * qy - vmax * vmax)
    if disc < 0.0:
        return False, 0.0, 0.0
    s = math.sqrt(disc)
    t_lo = -b - s
    t_hi = -b + s
    for j in range(k):
        denom = dx * n[j, 0] + dy * n[j, 1]
        numer = (q[j, 0] - qx) * n[j, 0] + (q[j, 1] - qy) * n[j, 1]  # need t * denom >= numer
        if abs(denom) <= _EPS:
            if numer > _EPS:  # parallel and line k lies wholly outside constraint j
                return False, 0.0, 0.0
            continue
        t = numer / denom
        if denom > 0.0:
            if t > t_lo:
                t_lo = t
        elif t < t_hi:
            t_hi = t
        if t_lo > t_hi:
            return False, 0.0, 0.0
    if direction:
        proj = dx * ox + dy * oy
        if proj > _EPS:
            t = t_hi
        elif proj < -_EPS:
            t = t_lo
        else:  # objective flat along the line: any point; take the one nearest the old line point
            t = min(max(0.0, t_lo), t_hi)
    else:
        t = (ox - qx) * dx + (oy - qy) * dy
        t = min(max(t, t_lo), t_hi)
    return True, qx + t * dx, qy + t * dy


@njit(cache=True)
def lp2(q, n, count, vmax, ox, oy, direction):
    """2D LP over constraints ``0..count-1`` and the disc ``|v| <= vmax``.

    Objective: closest point to ``(ox, oy)``, or (``direction``) the farthest point along the unit
    vector ``(ox, oy)``. Returns ``(fail, vx, vy)``: ``fail == count`` on success, else the index
    of the first constraint that made the set empty, with the optimum over ``0..fail-1``.
    """
    if direction:
        vx, vy = ox * vmax, oy * vmax
    else:
        norm = math.sqrt(ox * ox + oy * oy)
        if norm > vmax:
            vx, vy = ox * vmax / norm, oy * vmax / norm
        else:
            vx, vy = ox, oy
    for k in range(count):
        if (vx - q[k, 0]) * n[k, 0] + (vy - q[k, 1]) * n[k, 1] < -_EPS:
            ok, nx, ny = _lp1(q, n, k, vmax, ox, oy, direction)
            if not ok:
                return k, vx, vy
            vx, vy = nx, ny
    return count, vx, vy


@njit(cache=True)
def lp3(q, n, count, n_hard, begin, vmax, vx, vy):
    """Minimise the largest violation of constraints ``n_hard..count-1`` over the disc, keeping
    ``0..n_hard-1`` hard. ``(vx, vy)`` must satisfy constraints ``0..begin-1``. Returns ``(vx, vy)``.
    """
    d = 0.0  # current max violation (a lower clamp at 0: satisfied constraints cost nothing)
    pq = np.empty((count, 2))
    pn = np.empty((count, 2))
    for i in range(begin, count):
        nix, niy = n[i, 0], n[i, 1]
        if (q[i, 0] - vx) * nix + (q[i, 1] - vy) * niy <= d + _EPS:
            continue
        # On plane i of the 3D program: d = delta_i(v). Constraint j becomes
        # delta_j(v) <= delta_i(v)  <=>  v . (n_j - n_i) >= q_j . n_j - q_i . n_i.
        m = 0
        for j in range(n_hard):
            pq[m, 0], pq[m, 1] = q[j, 0], q[j, 1]
            pn[m, 0], pn[m, 1] = n[j, 0], n[j, 1]
            m += 1
        ci = q[i, 0] * nix + q[i, 1] * niy
        for j in range(n_hard, i):
            mx, my = n[j, 0] - nix, n[j, 1] - niy
            norm = math.sqrt(mx * mx + my * my)
            if norm < _EPS:  # parallel, same side: delta_j - delta_i is constant and was <= 0
                continue
            c = (q[j, 0] * n[j, 0] + q[j, 1] * n[j, 1] - ci) / norm
            pn[m, 0], pn[m, 1] = mx / norm, my / norm
            pq[m, 0], pq[m, 1] = pn[m, 0] * c, pn[m, 1] * c
            m += 1
        # minimise delta_i  <=>  maximise v . n_i
        fail, nx, ny = lp2(pq, pn, m, vmax, nix, niy, True)
        if fail == m:  # else a rounding failure: the old v is still the best known
            vx, vy = nx, ny
        d = (q[i, 0] - vx) * nix + (q[i, 1] - vy) * niy
    return vx, vy


@njit(cache=True)
def solve(q, n, count, n_hard, vmax, px, py):
    """Velocity closest to ``(px, py)`` in the disc and every half-plane; if none exists, the one
    of least maximal violation (obstacles kept hard when they allow it). Returns ``(feasible, vx, vy)``.
    """
    fail, vx, vy = lp2(q, n, count, vmax, px, py, False)
    if fail == count:
        return True, vx, vy
    if fail < n_hard:  # the hard constraints alone are infeasible: relax them all
        vx, vy = lp3(q, n, count, 0, fail, vmax, vx, vy)
    else:
        vx, vy = lp3(q, n, count, n_hard, fail, vmax, vx, vy)
    return False, vx, vy


def solve_lp(points: np.ndarray, normals: np.ndarray, vmax: float, v_pref, n_hard: int = 0) -> tuple[np.ndarray, bool]:
    """Python entry to :func:`solve`: half-planes ``points [K, 2]``, unit ``normals [K, 2]``.

    Returns ``(v [2], feasible)``.
    """
    q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    nn = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 2)
    ok, vx, vy = solve(q, nn, q.shape[0], n_hard, float(vmax), float(v_pref[0]), float(v_pref[1]))
    return np.array([vx, vy]), bool(ok)


@njit(cache=True)
def orca_halfplane(px, py, wx, wy, r, tau, dt):
    """``(ux, uy, nx, ny)``: the smallest change ``u`` of relative velocity ``w = v_A - v_B`` that
    reaches the boundary of ``VO^tau`` for relative position ``p = p_B - p_A`` and combined radius
    ``r``, and the boundary's outward unit normal ``n``. Overlapping agents use ``D(p/dt, r/dt)``.
    """
    dist2 = px * px + py * py
    r2 = r * r
    if dist2 > r2:
        # w relative to the cut-off disc centre p / tau
        cx, cy = wx - px / tau, wy - py / tau
        c2 = cx * cx + cy * cy
        dot = cx * px + cy * py
        # The closest boundary point is on the cut-off arc when the angle between c and -p is
        # below 90 deg - alpha (sin alpha = r / |p|):  -c.p > r |c|.
        if dot < 0.0 and dot * dot > r2 * c2:
            cn = math.sqrt(c2)
            if cn < _EPS:  # at the disc centre: push straight back towards the apex
                nx, ny = -px / math.sqrt(dist2), -py / math.sqrt(dist2)
                cn = 0.0
            else:
                nx, ny = cx / cn, cy / cn
            m = r / tau - cn
            return m * nx, m * ny, nx, ny
        # Otherwise on a leg: the tangent from the apex, rotated by +-alpha from p.
        leg = math.sqrt(dist2 - r2)
        if px * wy - py * wx > 0.0:  # w left of p: left leg, outward normal to its left
            dx = (px * leg - py * r) / dist2
            dy = (px * r + py * leg) / dist2
            nx, ny = -dy, dx
        else:  # right leg, outward normal to its right
            dx = (px * leg + py * r) / dist2
            dy = (-px * r + py * leg) / dist2
            nx, ny = dy, -dx
        s = wx * dx + wy * dy
        return s * dx - wx, s * dy - wy, nx, ny
    # Overlap: leave the disc D(p / dt, r / dt) within one step.
    cx, cy = wx - px / dt, wy - py / dt
    cn = math.sqrt(cx * cx + cy * cy)
    if cn < _EPS:
        dn = math.sqrt(dist2)
        if dn < _EPS:
            nx, ny = 1.0, 0.0
        else:
            nx, ny = -px / dn, -py / dn
    else:
        nx, ny = cx / cn, cy / cn
    m = r / dt - cn
    return m * nx, m * ny, nx, ny


@njit(cache=True)
def lidar_obstacle_points(
    ranges, cos_a, sin_a, max_range, max_dist, spacing, node_px, node_py, node_r, n_nodes, tol,
    out,
):  # fmt: skip
    """Static-obstacle points from one LiDAR scan, nearest first, at most ``out.shape[0]``.

    Hits farther than ``max_dist`` or on a detected agent (within its radius + ``tol`` of a
    visible node ``node_p*`` / ``node_r``) are dropped. Along each run of consecutive hits (a
    jump over ``spacing`` starts a new run) a point is kept when it lies ``spacing`` or more from
    the last kept one, and at both ends of the run; so discs of radius R about the kept points
    cover the seen surface grown by ``sqrt(R^2 - spacing^2 / 4)``. Writes ``out [K, 2]`` (robot
    frame) and returns how many it wrote.
    """
    n_rays = ranges.shape[0]
    hx = np.empty(n_rays)
    hy = np.empty(n_rays)
    ok = np.zeros(n_rays, dtype=np.bool_)
    for k in range(n_rays):
        rk = ranges[k]
        if rk >= max_range - 1e-6 or rk > max_dist or not (rk > 0.0):
            continue
        x, y = rk * cos_a[k], rk * sin_a[k]
        on_agent = False
        for j in range(n_nodes):
            ex, ey = x - node_px[j], y - node_py[j]
            lim = node_r[j] + tol
            if ex * ex + ey * ey < lim * lim:
                on_agent = True
                break
        if not on_agent:
            hx[k], hy[k] = x, y
            ok[k] = True
    sp2 = spacing * spacing
    kept = np.empty(n_rays, dtype=np.int64)
    n_kept = 0
    last = -1
    for k in range(n_rays):
        if not ok[k]:
            continue
        start = k == 0 or not ok[k - 1]
        if not start:
            dx, dy = hx[k] - hx[k - 1], hy[k] - hy[k - 1]
            start = dx * dx + dy * dy > sp2
        end = k == n_rays - 1 or not ok[k + 1]
        if not end:
            dx, dy = hx[k + 1] - hx[k], hy[k + 1] - hy[k]
            end = dx * dx + dy * dy > sp2
        far = True
        if last >= 0 and not start:
            dx, dy = hx[k] - hx[last], hy[k] - hy[last]
            far = dx * dx + dy * dy >= sp2
        if start or end or far:
            kept[n_kept] = k
            n_kept += 1
            last = k
    # the nearest ones first, as many as fit
    d = np.empty(n_kept)
    for i in range(n_kept):
        d[i] = ranges[kept[i]]
    order = np.argsort(d)
    count = min(n_kept, out.shape[0])
    for i in range(count):
        k = kept[order[i]]
        out[i, 0] = hx[k]
        out[i, 1] = hy[k]
    return count


@njit(cache=True)
def orca_batch(
    lidar,  # [B, L] ranges (m)
    cos_a,  # [L] ray directions
    sin_a,  # [L]
    goal,  # [B, 2] goal, robot frame (m)
    vel,  # [B, 2] current velocity, robot frame (m/s)
    radius,  # [B] (m)
    pref_speed,  # [B] (m/s)
    node_p0,  # [B, N, 2] observed positions, robot frame (m)
    node_p1,  # [B, N, 2] one-step predicted positions (m)
    node_r,  # [B, N] radii (m)
    node_is_robot,  # [B, N] bool
    mask,  # [B, N] bool
    active,  # [B] bool
    max_range,
    dt,
    time_horizon,
    min_horizon,
    obstacle_horizon,
    neighbor_dist,
    max_neighbors,
    obstacle_dist,
    obstacle_spacing,
    max_obstacle_points,
    obstacle_radius,
    agent_filter_tol,
    safety_margin,
    robot_responsibility,
    human_responsibility,
    bias_angle,  # [B] clockwise turn of the preferred velocity when constrained (rad)
    blocked_bias,  # extra clockwise turn when fully blocked (rad)
    out,  # [B, 2] the velocities
    feasible,  # [B] bool: whether every ORCA half-plane could be met
):
    """ORCA for every agent of a flat observation batch; writes robot-frame velocities to ``out``."""
    B = lidar.shape[0]
    N = node_p0.shape[1]
    cap = max_obstacle_points + N
    q = np.empty((cap, 2))
    nrm = np.empty((cap, 2))
    obs_pts = np.empty((max_obstacle_points, 2))
    npx = np.empty(N)
    npy = np.empty(N)
    nr = np.empty(N)
    nd = np.empty(N)
    nidx = np.empty(N, dtype=np.int64)
    sel = np.empty((N, 6))  # chosen neighbours: p (2), v_A - v_B (2), combined radius, share
    for b in range(B):
        if not active[b]:
            out[b, 0] = 0.0
            out[b, 1] = 0.0
            feasible[b] = True
            continue
        gx, gy = goal[b, 0], goal[b, 1]
        vax, vay = vel[b, 0], vel[b, 1]
        ra = radius[b]
        vmax = pref_speed[b]
        # preferred velocity: straight to the goal, arriving without overshoot
        gd = math.sqrt(gx * gx + gy * gy)
        if gd > 1e-12:
            sp = min(vmax, gd / dt)
            pvx, pvy = gx / gd * sp, gy / gd * sp
        else:
            pvx, pvy = 0.0, 0.0
        # visible neighbours (skip the ego node 0)
        m_nb = 0
        for j in range(1, N):
            if not mask[b, j]:
                continue
            px, py = node_p0[b, j, 0], node_p0[b, j, 1]
            rj = node_r[b, j]
            npx[m_nb], npy[m_nb], nr[m_nb] = px, py, rj
            nd[m_nb] = math.sqrt(px * px + py * py) - rj - ra
            nidx[m_nb] = j
            m_nb += 1
        # static obstacle points (LiDAR hits not on a visible agent) -> hard constraints first
        n_obs = lidar_obstacle_points(
            lidar[b], cos_a, sin_a, max_range, obstacle_dist, obstacle_spacing, npx, npy, nr, m_nb,
            agent_filter_tol, obs_pts,
        )  # fmt: skip
        count = 0
        r_obs = ra + obstacle_radius + safety_margin
        for k in range(n_obs):
            ux, uy, nx, ny = orca_halfplane(obs_pts[k, 0], obs_pts[k, 1], vax, vay, r_obs, obstacle_horizon, dt)
            q[count, 0], q[count, 1] = vax + ux, vay + uy
            nrm[count, 0], nrm[count, 1] = nx, ny
            count += 1
        n_hard = count
        # nearest max_neighbors within neighbor_dist (surface distance), nearest first
        m_sel = 0
        while m_sel < max_neighbors:
            best = -1
            best_d = neighbor_dist
            for i in range(m_nb):
                if nd[i] <= best_d:
                    best_d = nd[i]
                    best = i
            if best < 0:
                break
            nd[best] = np.inf
            j = nidx[best]
            px, py = npx[best], npy[best]
            sel[m_sel, 0], sel[m_sel, 1] = px, py
            sel[m_sel, 2] = vax - (node_p1[b, j, 0] - px) / dt  # relative velocity v_A - v_B
            sel[m_sel, 3] = vay - (node_p1[b, j, 1] - py) / dt
            sel[m_sel, 4] = ra + nr[best] + safety_margin
            sel[m_sel, 5] = robot_responsibility if node_is_robot[b, j] else human_responsibility
            m_sel += 1
        count = n_hard + m_sel
        # Solve with the full horizon; while infeasible, halve it (down to min_horizon): the
        # nearer-term constraints are weaker, so the robot at least avoids the first contacts.
        tau = time_horizon
        while True:
            for i in range(m_sel):
                ux, uy, nx, ny = orca_halfplane(sel[i, 0], sel[i, 1], sel[i, 2], sel[i, 3], sel[i, 4], tau, dt)
                k = n_hard + i
                q[k, 0], q[k, 1] = vax + sel[i, 5] * ux, vay + sel[i, 5] * uy
                nrm[k, 0], nrm[k, 1] = nx, ny
            ok, vx, vy = solve(q, nrm, count, n_hard, vmax, pvx, pvy)
            if ok or tau <= min_horizon:
                break
            tau = max(0.5 * tau, min_horizon)
        if (vx - pvx) ** 2 + (vy - pvy) ** 2 > 1e-8:
            # Constrained: aim to the right. A symmetric scene (e.g. robots on a circle) gives
            # a mirror-symmetric constraint set whose optimum is pure braking: a deadlock.
            # A common right-hand bias, stronger the more blocked, makes it a roundabout.
            pp = pvx * pvx + pvy * pvy
            progress = (vx * pvx + vy * pvy) / pp if pp > 1e-12 else 1.0
            ang = bias_angle[b] + blocked_bias * min(max(1.0 - progress, 0.0), 1.0)
            bc, bs = math.cos(ang), math.sin(ang)
            bx = bc * pvx + bs * pvy
            by = -bs * pvx + bc * pvy
            ok, vx, vy = solve(q, nrm, count, n_hard, vmax, bx, by)
        feasible[b] = ok
        sp = math.sqrt(vx * vx + vy * vy)
        if not (sp <= vmax):  # rounding, or NaN from degenerate input
            if math.isfinite(sp) and sp > 0.0:
                vx, vy = vx * vmax / sp, vy * vmax / sp
            else:
                vx, vy = 0.0, 0.0
        out[b, 0] = vx
        out[b, 1] = vy
