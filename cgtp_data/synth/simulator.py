"""Microscopic traffic simulation of one scene, vectorised in numpy across vehicles.

Models (all SI units: metres, seconds):

- **Longitudinal: IDM** (Treiber, Hennecke, Helbing 2000). ``a = a_max [1 - (v / v0)^4 - (s* / s)^2]``
  with ``s* = s0 + max(0, v T + v dv / (2 sqrt(a_max b)))``. The most constraining of all leaders
  is used: vehicles ahead on the same lanes of the route, vehicles on a diverging or zipper-merging
  lane projected into the route, and virtual stopped obstacles at conflict zones. ``v0`` is capped
  by the route's curve-speed envelope, so vehicles slow down before turns.
- **Right of way** at crossing / merging conflict zones: the lower-ranked vehicle (minor road, left
  turn) accepts the gap when the other arrives later than its critical gap (and later than its
  own clearing time plus a margin), and then commits; else it stops before the zone. A priority
  vehicle brakes for a committed yielder still in the zone.
- **Lateral: MOBIL** (Kesting, Treiber, Helbing 2007), evaluated every 0.5 s for vehicles on
  multi-lane roads: change if ``a~_c - a_c + p (a~_n - a_n + a~_o - a_o) > a_th + bias`` and the new
  follower need not brake harder than ``b_safe``. Mandatory changes (a cut-in, leaving an
  acceleration lane) drop the incentive test. A change moves the vehicle to the neighbour lane's
  route with a lateral offset that decays along a quintic over ``T_lc`` seconds; while it still
  overlaps the old lane it is seen by, and sees, the vehicles of both lanes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from cgtp_data.maps.lane_graph import TurnDirection
from cgtp_data.synth.road_network import LaneKind, SynthMap
from cgtp_data.synth.routes import ROUTE_DS_M, Route, cached_route, extend_lanes, pair_relation
from cgtp_data.types import NDArrayBool, NDArrayF64, NDArrayI64

DT_S: Final = 0.1
MAX_DECEL_MPS2: Final = 8.0
LC_OCCUPY_M: Final = 1.2
"""While its offset from the new lane is above this, a lane-changing vehicle also occupies the old lane."""
MOBIL_EVERY: Final = 5
MOBIL_THRESHOLD_MPS2: Final = 0.3
KEEP_RIGHT_BIAS_MPS2: Final = 0.15
LOOKAHEAD_M: Final = 150.0
AUX_B_SAFE_MPS2: Final = 4.5
"""MOBIL safety limit when the acceleration lane runs out (merging drivers accept harder braking behind)."""
_MAX_ROUTE_POINTS: Final = 800
_MAX_LOCAL_LANES: Final = 1024


@dataclass
class VehicleSpec:
    """Initial state and behaviour of one simulated vehicle.

    Attributes:
        lanes: initial route lane sequence; ``s0`` is the arc length along it (m).
        v0: initial speed (m/s). v_des: desired speed (m/s).
        length, width: box (m).
        headway_s, a_max, b_comf, s_min: IDM time headway (s), max acceleration, comfortable
            deceleration (m/s^2), standstill gap (m).
        crit_gap_s: critical gap for crossing a priority stream (s).
        politeness: MOBIL p. b_safe: MOBIL safety limit (m/s^2). lc_duration_s: lane-change time.
        turns: turn plan for the coming intersections (used when a route is rebuilt).
        discretionary_lc: may change lanes for advantage.
        mandatory_side: +1 / -1: must change to the left / right neighbour after ``mandatory_after_s``.
        lc_ahead_of / lc_behind_of: a mandatory change only ends ahead of / behind this vehicle.
        yield_to: vehicle to let pass at a highway merge (zipper order forced), or -1. In a
            hidden-intention scene, the vehicle let pass does not follow the yielder meanwhile.
        hold_until_s: the *undecided* phase of a hidden-intention scene (``cgtp_data.synth.hidden``):
            before this time the vehicle changes no lane (not even off an acceleration lane), ignores
            ``yield_to`` and commits at no conflict zone (it approaches as if the gap were refused).
        go_before: after ``hold_until_s``, the vehicle takes its conflict zone with this vehicle first,
            whatever the gap (the "goes" decision), or -1.
        wait_for: the vehicle does not commit to its conflict zone with this vehicle before that
            vehicle has cleared it (the "does not go" decision), or -1.
    """

    lanes: list[int]
    s0: float
    v0: float
    v_des: float
    length: float = 4.6
    width: float = 1.9
    headway_s: float = 1.4
    a_max: float = 1.5
    b_comf: float = 2.0
    s_min: float = 2.0
    crit_gap_s: float = 4.5
    politeness: float = 0.3
    b_safe: float = 3.0
    lc_duration_s: float = 3.5
    turns: list[TurnDirection] = field(default_factory=list)
    discretionary_lc: bool = True
    mandatory_side: int = 0
    mandatory_after_s: float = 0.0
    lc_ahead_of: int = -1
    lc_behind_of: int = -1
    yield_to: int = -1
    take_exits: bool = False
    hold_until_s: float = 0.0
    go_before: int = -1
    wait_for: int = -1


@dataclass(frozen=True)
class SimResult:
    """Ground truth of a scene.

    Attributes:
        xy: (N, T, 2) float64, world metres. heading: (N, T) radians. speed: (N, T) m/s.
        lane: (N, T) int64, lane id of the route the vehicle follows at each step.
        s: (N, T) float64, arc length along the vehicle's route at each step (m); a lane change
            starts a new route, so compare ``s`` only between steps without one.
        lc_start_step: (N,) int64, step of the vehicle's first lane change, -1 if none.
        lc_from / lc_to: (N,) int64 lane ids of that change (-1 if none).
        accel: (N, T) float64, applied acceleration (m/s^2).
    """

    xy: NDArrayF64
    heading: NDArrayF64
    speed: NDArrayF64
    lane: NDArrayI64
    s: NDArrayF64
    lc_start_step: NDArrayI64
    lc_from: NDArrayI64
    lc_to: NDArrayI64
    accel: NDArrayF64


def _idm_scalar(v: float, v_lead: float, gap: float, spec: VehicleSpec, v0: float) -> float:
    free = (v / max(v0, 0.1)) ** 4
    if gap == math.inf:
        return spec.a_max * (1.0 - free)
    s_star = spec.s_min + max(0.0, v * spec.headway_s + v * (v - v_lead) / (2.0 * math.sqrt(spec.a_max * spec.b_comf)))
    return max(-MAX_DECEL_MPS2, spec.a_max * (1.0 - free - (s_star / max(gap, 0.2)) ** 2))


def _quintic(tau: NDArrayF64) -> NDArrayF64:
    t = np.clip(tau, 0.0, 1.0)
    return t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)


class Simulation:
    """The traffic of one or more scenes, simulated together (vectorised) but independently.

    Vehicles of different scenes never see each other, and each scene draws only from its own
    random generator in a fixed order, so a scene's result does not depend on what it is batched
    with. Build with ``[(specs, rng), ...]``, then ``run(num_steps)`` gives one result per scene.
    """

    def __init__(self, smap: SynthMap, scenes: list[tuple[list[VehicleSpec], np.random.Generator]]) -> None:
        self.smap = smap
        self.specs = [sp for specs, _ in scenes for sp in specs]
        self.rngs = [rng for _, rng in scenes]
        self.bounds = np.cumsum([0] + [len(specs) for specs, _ in scenes])
        self.scene = np.repeat(np.arange(len(scenes)), [len(specs) for specs, _ in scenes])
        specs = self.specs
        offset = self.bounds[self.scene]
        n = len(specs)
        self.n = n
        rmax = n + 4 + n // 4
        self.routes: list[Route] = []
        self.route_sets: list[frozenset[int]] = []
        self.route_partners: list[frozenset[int]] = []
        self.local: dict[int, int] = {}
        self.RXY = np.zeros((rmax, _MAX_ROUTE_POINTS, 2))
        self.RH = np.zeros((rmax, _MAX_ROUTE_POINTS))
        self.RENV = np.zeros((rmax, _MAX_ROUTE_POINTS))
        self.RLEN = np.zeros(rmax)
        self.lmax = 24
        self.RST = np.full((rmax, self.lmax), np.inf)
        self.RLL = np.zeros((rmax, self.lmax), dtype=np.int64)
        self.RLID = np.zeros((rmax, self.lmax), dtype=np.int64)
        self.RS = np.full((rmax, _MAX_LOCAL_LANES), np.nan)
        self.FLO = np.full((rmax, rmax), np.nan)
        self.FHI = np.full((rmax, rmax), np.nan)
        self.FOFF = np.full((rmax, rmax), np.nan)
        self.CA0 = np.full((rmax, rmax), np.nan)
        self.CA1 = np.full((rmax, rmax), np.nan)
        self.CB0 = np.full((rmax, rmax), np.nan)
        self.CB1 = np.full((rmax, rmax), np.nan)
        self.CY = np.zeros((rmax, rmax), dtype=bool)
        self.RI = np.zeros((rmax, rmax), dtype=bool)  # route a can see a vehicle on route b ahead
        self.any_conflict = False
        self.route_scene: list[int] = []
        self.scene_routes: dict[int, list[int]] = {}
        self.rp = np.array([self._add_route(cached_route(smap, tuple(sp.lanes)), int(self.scene[i]))
                            for i, sp in enumerate(specs)], dtype=np.int64)
        self.r2 = np.full(n, -1, dtype=np.int64)
        self.s = np.array([sp.s0 for sp in specs])
        self.s2 = np.zeros(n)
        self.v = np.array([sp.v0 for sp in specs])
        self.d = np.zeros(n)
        self.lc_t0 = np.zeros(n)
        self.lc_T = np.ones(n)
        self.lc_d0 = np.zeros(n)
        self.lc_count = np.zeros(n, dtype=np.int64)
        self.lc_last_t = np.full(n, -1e9)
        self.mandatory = np.array([sp.mandatory_side for sp in specs], dtype=np.int64)
        self.discretionary = np.array([sp.discretionary_lc for sp in specs], dtype=bool)
        self.length = np.array([sp.length for sp in specs])
        self.width = np.array([sp.width for sp in specs])
        self.v_des = np.array([sp.v_des for sp in specs])
        self.T = np.array([sp.headway_s for sp in specs])
        self.a_max = np.array([sp.a_max for sp in specs])
        self.b = np.array([sp.b_comf for sp in specs])
        self.s0 = np.array([sp.s_min for sp in specs])
        self.tc = np.array([sp.crit_gap_s for sp in specs])
        self.sqrt_ab2 = 2.0 * np.sqrt(self.a_max * self.b)
        self.yield_to = np.array([sp.yield_to for sp in specs], dtype=np.int64)
        self.yield_to = np.where(self.yield_to >= 0, self.yield_to + offset, -1)
        self.lc_ahead_of = np.array([sp.lc_ahead_of for sp in specs], dtype=np.int64)
        self.lc_ahead_of = np.where(self.lc_ahead_of >= 0, self.lc_ahead_of + offset, -1)
        self.lc_behind_of = np.array([sp.lc_behind_of for sp in specs], dtype=np.int64)
        self.lc_behind_of = np.where(self.lc_behind_of >= 0, self.lc_behind_of + offset, -1)
        self.hold_until = np.array([sp.hold_until_s for sp in specs])
        self.go_before = np.array([sp.go_before for sp in specs], dtype=np.int64)
        self.go_before = np.where(self.go_before >= 0, self.go_before + offset, -1)
        self.wait_for = np.array([sp.wait_for for sp in specs], dtype=np.int64)
        self.wait_for = np.where(self.wait_for >= 0, self.wait_for + offset, -1)
        self.any_hidden = bool((self.hold_until > 0).any() or (self.go_before >= 0).any() or (self.wait_for >= 0).any())
        self._arange = np.arange(n)
        self.vp_i, self.vp_j, self.vp_start = self._pairs(self._arange)
        pair_index = {(a, b): k for k, (a, b) in enumerate(zip(self.vp_i.tolist(), self.vp_j.tolist(), strict=True))}
        self.vp_rev = np.array([pair_index[(b, a)] for a, b in zip(self.vp_i.tolist(), self.vp_j.tolist(),
                                                                     strict=True)], dtype=np.int64)
        self._route_version = 0  # bumped whenever a vehicle's routes change (cached pair subsets expire)
        self._entry_key: tuple[int, tuple[int, ...]] = (-1, ())
        self._entry_pairs = (self.vp_i, self.vp_j)
        self._conflict_key = -1
        self._conflict_pairs = np.zeros(0, dtype=np.int64)
        self.committed = np.zeros(len(self.vp_i), dtype=bool)  # (i yields to j) i has committed to go
        self.cleared = np.zeros(len(self.vp_i), dtype=bool)  # j has left the conflict zone with i
        self.acc = np.zeros(n)
        self.free_acc = np.zeros(n)
        self.t_s = 0.0

    # ------------------------------------------------------------------ routes
    def _add_route(self, route: Route, scene: int) -> int:
        r = len(self.routes)
        if r >= self.RXY.shape[0]:
            self._grow()
        m = min(route.xy.shape[0], _MAX_ROUTE_POINTS)
        self.RXY[r, :m] = route.xy[:m]
        self.RXY[r, m:] = route.xy[m - 1]
        self.RH[r, :m] = route.heading[:m]
        self.RH[r, m:] = route.heading[m - 1]
        self.RENV[r, :m] = route.v_env[:m]
        self.RENV[r, m:] = 0.0  # the end of a route is a dead end: stop there
        self.RLEN[r] = min(route.length_m, (_MAX_ROUTE_POINTS - 1) * ROUTE_DS_M)
        nl = min(len(route.lanes), self.lmax)
        self.RST[r, :nl] = route.starts[:nl]
        for i, lid in enumerate(route.lanes[:nl]):
            k = self.local.setdefault(lid, len(self.local))
            if k >= self.RS.shape[1]:
                self.RS = np.concatenate([self.RS, np.full_like(self.RS, np.nan)], axis=1)
            self.RLL[r, i] = k
            self.RLID[r, i] = lid
            self.RS[r, k] = route.starts[i]
        lanes = frozenset(route.lanes)
        partners = frozenset().union(*(self.smap.relations(lid).keys() for lid in route.lanes))
        self.routes.append(route)
        self.route_sets.append(lanes)
        self.route_partners.append(partners)
        self.route_scene.append(scene)
        same_scene = self.scene_routes.setdefault(scene, [])
        self.RI[r, r] = True
        for q in same_scene:
            if partners & self.route_sets[q]:
                self._set_relation(r, q)
            if self.route_partners[q] & lanes:
                self._set_relation(q, r)
            shared = bool(lanes & self.route_sets[q])
            self.RI[r, q] = shared or not math.isnan(self.FLO[r, q])
            self.RI[q, r] = shared or not math.isnan(self.FLO[q, r])
        same_scene.append(r)
        return r

    def _set_relation(self, a: int, b: int) -> None:
        rel = pair_relation(self.smap, self.routes[a], self.routes[b])
        self.FLO[a, b], self.FHI[a, b], self.FOFF[a, b] = rel.follow_lo, rel.follow_hi, rel.follow_off
        self.CA0[a, b], self.CA1[a, b], self.CB0[a, b], self.CB1[a, b] = rel.a0, rel.a1, rel.b0, rel.b1
        self.CY[a, b] = rel.a_yields
        if not math.isnan(rel.a0):
            self.any_conflict = True

    def _grow(self) -> None:
        extra = max(12, self.RXY.shape[0] // 2)
        for name in ("RXY", "RH", "RENV", "RLEN", "RST", "RLL", "RLID", "RS"):
            arr = getattr(self, name)
            pad = np.full((extra, *arr.shape[1:]), np.inf if name == "RST" else (np.nan if name == "RS" else 0),
                          dtype=arr.dtype)
            setattr(self, name, np.concatenate([arr, pad]))
        for name in ("FLO", "FHI", "FOFF", "CA0", "CA1", "CB0", "CB1", "CY", "RI"):
            arr = getattr(self, name)
            r = arr.shape[0]
            fill: float | bool = False if name in ("CY", "RI") else np.nan
            new = np.full((r + extra, r + extra), fill, dtype=arr.dtype)
            new[:r, :r] = arr
            setattr(self, name, new)

    def _lane_index(self, routes: NDArrayI64, s: NDArrayF64) -> NDArrayI64:
        return (s[:, None] >= self.RST[routes]).sum(axis=1) - 1

    def current_lanes(self) -> NDArrayI64:
        return self.RLID[self.rp, self._lane_index(self.rp, self.s)]

    # ------------------------------------------------------------------ geometry
    def _pose(self) -> tuple[NDArrayF64, NDArrayF64]:
        f = np.clip(self.s / ROUTE_DS_M, 0.0, _MAX_ROUTE_POINTS - 1.001)
        k = f.astype(np.int64)
        w = (f - k)[:, None]
        p = self.RXY[self.rp, k] * (1.0 - w) + self.RXY[self.rp, k + 1] * w
        h = self.RH[self.rp, k]
        normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
        xy = p + self.d[:, None] * normal
        in_lc = self.r2 >= 0
        if in_lc.any():
            tau = (self.t_s - self.lc_t0) / self.lc_T
            t = np.clip(tau, 0.0, 1.0)
            dq = 30.0 * t * t * (1.0 - t) * (1.0 - t) / self.lc_T
            lat_v = np.where(in_lc, -self.lc_d0 * dq, 0.0)
            h = h + np.arctan2(lat_v, np.maximum(self.v, 0.5))
        return xy, h

    # ------------------------------------------------------------------ one step
    def _pairs(self, veh: NDArrayI64) -> tuple[NDArrayI64, NDArrayI64, NDArrayI64]:
        """All (observer, other) index pairs of entries ``veh`` within a scene, other vehicle only.

        Returns:
            (P,) observer and (P,) other entry indices, sorted by observer, and (E,) the first pair
            of each observer (for ``reduceat``; every entry has at least one pair: scenes hold A and B).
        """
        scene_e = self.scene[veh]
        mask = (scene_e[:, None] == scene_e[None, :]) & (veh[:, None] != veh[None, :])
        o_all, e_all = np.nonzero(mask)  # row-major: sorted by observer
        starts = np.searchsorted(o_all, np.arange(len(veh)))
        return o_all.astype(np.int64), e_all.astype(np.int64), starts

    def _accelerations(self, xy: NDArrayF64, heading: NDArrayF64) -> NDArrayF64:
        n = self.n
        sec = np.flatnonzero((self.r2 >= 0) & (np.abs(self.d) > LC_OCCUPY_M))
        if sec.size:
            ev = np.concatenate([self._arange, sec])
            er = np.concatenate([self.rp, self.r2[sec]])
            es = np.concatenate([self.s, self.s2[sec]])
        else:
            ev, er, es = self._arange, self.rp, self.s
        key = (self._route_version, tuple(sec.tolist()))
        if key != self._entry_key:
            # only pairs whose routes share a lane or a diverge / zipper stretch can be leaders
            po_all, pe_all, _ = self._pairs(ev) if sec.size else (self.vp_i, self.vp_j, self.vp_start)
            keep = self.RI[er[po_all], er[pe_all]]
            self._entry_pairs = (po_all[keep], pe_all[keep])
            self._entry_key = key
        po, pe = self._entry_pairs
        li = self._lane_index(er, es)
        ln = self.RLL[er, li]
        u = es - self.RST[er, li]
        ro, rc = er[po], er[pe]
        so, se = es[po], es[pe]
        lon = self.RS[ro, ln[pe]] + u[pe]
        flo = self.FLO[ro, rc]
        vf = (se >= flo) & (se <= self.FHI[ro, rc])
        if vf.any():
            lon = np.where(np.isnan(lon) & vf, se + self.FOFF[ro, rc], lon)
        vo_i, ve_i = ev[po], ev[pe]
        gap = lon - so - 0.5 * (self.length[vo_i] + self.length[ve_i])
        valid = (lon > so) & (gap < LOOKAHEAD_M)
        if self.any_hidden:  # a decided yielder (hidden intention) is not a leader of the one it lets pass
            valid &= ~((self.yield_to[ve_i] == vo_i) & (self.t_s >= self.hold_until[ve_i]))
        vo = self.v[vo_i]
        s_star = self.s0[vo_i] + np.maximum(0.0, vo * self.T[vo_i] + vo * (vo - self.v[ve_i]) / self.sqrt_ab2[vo_i])
        term_pair = np.where(valid, (s_star / np.maximum(gap, 0.2)) ** 2, 0.0)
        term_e = np.zeros(len(ev))
        np.maximum.at(term_e, po, term_pair)
        term = term_e[:n].copy()
        if sec.size:
            np.maximum.at(term, sec, term_e[n:])
        if self.any_conflict:
            term = np.maximum(term, self._conflict_term())
        k = np.clip((self.s / ROUTE_DS_M).astype(np.int64), 0, _MAX_ROUTE_POINTS - 1)
        v0 = np.minimum(self.v_des, self.RENV[self.rp, k])
        if (self.yield_to >= 0).any():
            y_term, y_cap = self._yield_term()
            term = np.maximum(term, y_term)
            v0 = np.minimum(v0, y_cap)
        free = (self.v / np.maximum(v0, 0.1)) ** 4
        self.free_acc = self.a_max * (1.0 - free)
        return np.clip(self.a_max * (1.0 - free - term), -MAX_DECEL_MPS2, self.a_max)

    def _obstacle_term(self, gap: NDArrayF64) -> NDArrayF64:
        """IDM interaction term of a stopped obstacle ``gap`` metres ahead, (N,) -> (N,)."""
        s_star = self.s0 + self.v * self.T + self.v * self.v / self.sqrt_ab2
        return np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.2)) ** 2, 0.0)

    def _conflict_term(self) -> NDArrayF64:
        if self._conflict_key != self._route_version:
            sel = ~np.isnan(self.CA0[self.rp[self.vp_i], self.rp[self.vp_j]])
            self._conflict_pairs = np.flatnonzero(sel)
            self._conflict_key = self._route_version
        k = self._conflict_pairs
        if k.size == 0:
            return np.zeros(self.n)
        i, j = self.vp_i[k], self.vp_j[k]
        ri, rj = self.rp[i], self.rp[j]
        a0, a1, b0, b1 = self.CA0[ri, rj], self.CA1[ri, rj], self.CB0[ri, rj], self.CB1[ri, rj]
        has = np.ones(k.size, dtype=bool)
        yields = self.CY[ri, rj]
        cleared, committed = self.cleared[k], self.committed[k]
        half = 0.5 * self.length
        front, rear = self.s + half, self.s - half
        cleared |= rear[j] > b1
        inside_j = (front[j] > b0) & ~cleared
        t_j = np.maximum(b0 - front[j], 0.0) / np.maximum(self.v[j], 0.5)
        dist_clear = np.maximum(a1 - rear[i], 0.0)
        a = self.a_max[i]
        vi = self.v[i]
        t_clear = (-vi + np.sqrt(vi * vi + 2.0 * a * dist_clear)) / a
        gap_ok = (t_j > np.maximum(self.tc[i], t_clear + 1.5)) & ~inside_j
        before = front[i] < a0 + 0.5
        waiting = yields & ~cleared & ~committed & before
        near = (a0 - front[i]) < (vi * vi) / (2.0 * self.b[i]) + 4.0
        if self.any_hidden:  # hidden-intention decisions (VehicleSpec.hold_until_s / go_before / wait_for)
            gap_ok = (gap_ok | (self.go_before[i] == j)) & ~((self.wait_for[i] == j) & ~cleared)
            gap_ok &= self.t_s >= self.hold_until[i]  # undecided: approach as if the gap were refused
        commit_now = waiting & gap_ok & near
        committed |= commit_now | (yields & ~before & ~cleared)
        self.cleared[k] = cleared
        self.committed[k] = committed
        stop = waiting & ~gap_ok
        prio = has & ~yields & self.committed[self.vp_rev[k]] & (rear[j] < b1) & before
        obstacle = np.full(self.n, np.inf)
        np.minimum.at(obstacle, i, np.where(stop | prio, a0 - 1.0 - front[i], np.inf))
        return self._obstacle_term(obstacle)

    def _yield_term(self) -> tuple[NDArrayF64, NDArrayF64]:
        """Forced order at a highway merge: i lets ``yield_to[i]`` pass before it merges.

        While the other is not yet clearly ahead (projected by distance to the merge point), i
        holds its speed below the other's; once the other is ahead, i follows its projection.

        Returns:
            (N,) IDM interaction terms and (N,) caps on the desired speed (m/s, inf where none).
        """
        term = np.zeros(self.n)
        cap = np.full(self.n, np.inf)
        lanes = self.current_lanes()
        for i in np.flatnonzero(self.yield_to >= 0).tolist():
            if self.t_s < self.hold_until[i]:
                continue
            j = int(self.yield_to[i])
            if self.smap.meta[int(lanes[i])].kind is LaneKind.HIGHWAY and self.r2[i] < 0:
                self.yield_to[i] = -1
                continue
            pi = self._merge_point(int(self.rp[i]))
            pj = self._merge_point(int(self.rp[j]))
            if pi is None or pj is None or self.s[j] > pj + 30.0:
                continue
            lon = self.s[j] + (pi - pj)
            gap = lon - self.s[i] - 0.5 * (self.length[i] + self.length[j])
            if gap < 2.0:
                cap[i] = max(self.v[j] - 4.0, 3.0)
                continue
            v = self.v[i]
            s_star = self.s0[i] + max(0.0, v * self.T[i] + v * (v - self.v[j]) / self.sqrt_ab2[i])
            term[i] = (s_star / gap) ** 2
        return term, cap

    def _merge_point(self, r: int) -> float | None:
        """Arc length along route ``r`` of the end of the first taper, or of the main lane beside it."""
        route = self.routes[r]
        for ramp in self.smap.ramps:
            for lid in (ramp.taper, ramp.main_lanes[-1]):
                if lid in self.route_sets[r]:
                    i = route.lanes.index(lid)
                    return float(route.starts[i] + self.smap.lengths_m[lid])
        return None

    # ------------------------------------------------------------------ lane changes
    def _lane_changes(self, xy: NDArrayF64, heading: NDArrayF64, free_acc: NDArrayF64, discretionary: bool) -> None:
        lanes = self.current_lanes()
        # Only a vehicle held back by a leader can gain from a discretionary change (checked every
        # second); mandatory changes are checked every half second.
        wants = (self.mandatory != 0) | np.isin(lanes, self.smap.aux_lane_ids)
        if discretionary:
            wants |= self.discretionary & (free_acc - self.acc > MOBIL_THRESHOLD_MPS2)
        eligible = (self.r2 < 0) & (self.t_s - self.lc_last_t >= 3.0) & (self.v >= 2.0) & wants
        if self.any_hidden:
            eligible &= self.t_s >= self.hold_until
        for i in np.flatnonzero(eligible).tolist():
            spec = self.specs[i]
            lane_id = int(lanes[i])
            meta = self.smap.meta[lane_id]
            if meta.kind not in (LaneKind.STREET, LaneKind.HIGHWAY, LaneKind.AUX):
                continue
            mandatory = int(self.mandatory[i])
            if meta.kind is LaneKind.AUX:
                mandatory = 1  # the acceleration lane ends: merge (accepting harder braking behind)
            if mandatory and self.t_s < spec.mandatory_after_s and meta.kind is not LaneKind.AUX:
                continue
            if not mandatory and not spec.discretionary_lc:
                continue
            if self._dist_to_connector(i) < max(25.0, self.v[i] * spec.lc_duration_s + 8.0):
                continue
            seg = self.smap.lane(lane_id)
            sides = [mandatory] if mandatory else [1, -1]
            best: tuple[float, int, int] | None = None
            for side in sides:
                target = seg.left_neighbor if side > 0 else seg.right_neighbor
                if target is None or self.smap.meta[target].kind is LaneKind.AUX and not mandatory:
                    continue
                score = self._mobil(i, side, xy, heading, bool(mandatory), meta.kind is LaneKind.HIGHWAY)
                if score is not None and (best is None or score > best[0]):
                    best = (score, side, target)
            if best is not None:
                self._start_lane_change(i, lane_id, best[2], xy)
                xy, heading = self._pose()

    def _on_aux(self, i: int) -> bool:
        lane = int(self.RLID[self.rp[i], self._lane_index(self.rp[i:i + 1], self.s[i:i + 1])[0]])
        return self.smap.meta[lane].kind is LaneKind.AUX

    def _dist_to_connector(self, i: int) -> float:
        r = int(self.rp[i])
        route = self.routes[r]
        for k, lid in enumerate(route.lanes):
            if route.starts[k] + self.smap.lengths_m[lid] < self.s[i]:
                continue
            if self.smap.meta[lid].kind in (LaneKind.CONNECTOR, LaneKind.TAPER):
                return float(route.starts[k] - self.s[i])
        return math.inf

    def _mobil(self, i: int, side: int, xy: NDArrayF64, heading: NDArrayF64, mandatory: bool,
               highway: bool) -> float | None:
        spec = self.specs[i]
        t = np.array([math.cos(heading[i]), math.sin(heading[i])])
        nrm = np.array([-t[1], t[0]])
        rel = xy - xy[i]
        lon = rel @ t
        lat = rel @ nrm
        lane_w = 3.65
        others = self.scene == self.scene[i]
        others[i] = False
        in_target = others & (np.abs(lat - side * lane_w) < 1.7)
        in_current = others & (np.abs(lat) < 1.7)
        half = 0.5 * self.length
        v0_i = float(min(self.v_des[i], self.RENV[self.rp[i], int(self.s[i] / ROUTE_DS_M)]))

        def nearest(mask: NDArrayBool, ahead: bool) -> int:
            cand = np.flatnonzero(mask & ((lon > 0) if ahead else (lon <= 0)))
            if cand.size == 0:
                return -1
            return int(cand[np.argmin(lon[cand])] if ahead else cand[np.argmax(lon[cand])])

        def gap(back: int, front: int) -> float:
            return float(lon[front] - lon[back] - half[front] - half[back])

        def acc(k: int, lead: int, lead_is_i: bool = False) -> float:
            if lead < 0:
                return _idm_scalar(float(self.v[k]), 0.0, math.inf, self.specs[k], float(self.v_des[k]))
            g = float(lon[lead] - lon[k] - half[lead] - half[k])
            return _idm_scalar(float(self.v[k]), float(self.v[lead]), g, self.specs[k], float(self.v_des[k]))

        aux = mandatory and not highway and self._on_aux(i)
        b_safe = max(spec.b_safe, AUX_B_SAFE_MPS2) if aux else spec.b_safe
        new_lead = nearest(in_target, True)
        new_foll = nearest(in_target, False)
        old_lead = nearest(in_current, True)
        old_foll = nearest(in_current, False)
        if new_lead >= 0 and gap(i, new_lead) < 1.0:
            return None
        if new_foll >= 0 and gap(new_foll, i) < 1.0:
            return None
        ahead_of, behind_of = int(self.lc_ahead_of[i]), int(self.lc_behind_of[i])
        if ahead_of >= 0 and not (in_target[ahead_of] and lon[ahead_of] < 0):
            return None
        if behind_of >= 0 and lon[behind_of] <= 0:
            return None
        a_i_new = (
            _idm_scalar(float(self.v[i]), float(self.v[new_lead]), gap(i, new_lead), spec, v0_i)
            if new_lead >= 0 else _idm_scalar(float(self.v[i]), 0.0, math.inf, spec, v0_i)
        )
        a_n_new = 0.0
        if new_foll >= 0:
            a_n_new = _idm_scalar(float(self.v[new_foll]), float(self.v[i]), gap(new_foll, i), self.specs[new_foll],
                                  float(self.v_des[new_foll]))
            if a_n_new < -b_safe:
                return None
        if a_i_new < -b_safe:
            return None
        if mandatory:
            return 1.0
        a_i = float(self.acc[i])
        a_n = acc(new_foll, new_lead) if new_foll >= 0 else 0.0
        a_o = acc(old_foll, i) if old_foll >= 0 else 0.0
        a_o_new = acc(old_foll, old_lead) if old_foll >= 0 else 0.0
        incentive = a_i_new - a_i + spec.politeness * ((a_n_new - a_n) + (a_o_new - a_o))
        bias = (KEEP_RIGHT_BIAS_MPS2 if side < 0 else -KEEP_RIGHT_BIAS_MPS2) if highway else 0.0
        score = incentive + bias - MOBIL_THRESHOLD_MPS2
        return score if score > 0 else None

    def _start_lane_change(self, i: int, lane_from: int, lane_to: int, xy: NDArrayF64) -> None:
        spec = self.specs[i]
        r_old = int(self.rp[i])
        old = self.routes[r_old]
        k = old.lanes.index(lane_from)
        u = float(self.s[i] - old.starts[k])
        u_new = u * self.smap.lengths_m[lane_to] / self.smap.lengths_m[lane_from]
        passed = sum(1 for lid in old.lanes[:k] if self.smap.meta[lid].kind is LaneKind.CONNECTOR)
        min_len = u_new + float(self.v_des[i]) * 6.0 + 40.0
        rng = self.rngs[int(self.scene[i])]
        new_lanes = extend_lanes(self.smap, [lane_to], min_len, spec.turns[passed:], rng, spec.take_exits)
        r_new = self._add_route(cached_route(self.smap, tuple(new_lanes)), int(self.scene[i]))
        kk = min(int(u_new / ROUTE_DS_M), _MAX_ROUTE_POINTS - 2)
        h = self.RH[r_new, kk]
        p_new = self.RXY[r_new, kk] + (u_new / ROUTE_DS_M - kk) * (self.RXY[r_new, kk + 1] - self.RXY[r_new, kk])
        d0 = float((xy[i] - p_new) @ np.array([-math.sin(h), math.cos(h)]))
        self.r2[i] = r_old
        self.s2[i] = self.s[i]
        self.rp[i] = r_new
        self.s[i] = u_new
        self.d[i] = d0
        self.lc_d0[i] = d0
        self.lc_t0[i] = self.t_s
        self.lc_T[i] = spec.lc_duration_s
        self.lc_last_t[i] = self.t_s
        self.lc_count[i] += 1
        self._route_version += 1
        self.mandatory[i] = 0
        involved = (self.vp_i == i) | (self.vp_j == i)
        self.committed[involved] = False
        self.cleared[involved] = False
        self._lc_events.append((i, lane_from, lane_to))

    # ------------------------------------------------------------------ run
    def run(self, num_steps: int) -> list[SimResult]:
        n = self.n
        out_xy = np.zeros((n, num_steps, 2))
        out_h = np.zeros((n, num_steps))
        out_v = np.zeros((n, num_steps))
        out_lane = np.zeros((n, num_steps), dtype=np.int64)
        out_acc = np.zeros((n, num_steps))
        out_s = np.zeros((n, num_steps))
        lc_step = np.full(n, -1, dtype=np.int64)
        lc_from = np.full(n, -1, dtype=np.int64)
        lc_to = np.full(n, -1, dtype=np.int64)
        self._lc_events: list[tuple[int, int, int]] = []
        for step in range(num_steps):
            xy, h = self._pose()
            out_xy[:, step] = xy
            out_h[:, step] = h
            out_v[:, step] = self.v
            out_lane[:, step] = self.current_lanes()
            out_s[:, step] = self.s
            if step == num_steps - 1:
                break
            if step % MOBIL_EVERY == 0 and step > 0:
                self._lc_events = []
                self._lane_changes(xy, h, self.free_acc, step % (2 * MOBIL_EVERY) == 0)
                for i, a, b in self._lc_events:
                    if lc_step[i] < 0:
                        lc_step[i], lc_from[i], lc_to[i] = step, a, b
                if self._lc_events:
                    xy, h = self._pose()
            acc = self._accelerations(xy, h)
            self.acc = acc
            out_acc[:, step] = acc
            v_new = np.maximum(self.v + acc * DT_S, 0.0)
            stopping = (v_new == 0.0) & (acc < 0)
            ds = np.where(stopping, self.v * self.v / (2.0 * np.maximum(-acc, 1e-6)), 0.5 * (self.v + v_new) * DT_S)
            ds = np.minimum(ds, np.maximum(self.RLEN[self.rp] - self.s, 0.0))
            self.s += ds
            self.s2 += ds
            self.v = v_new
            self.t_s += DT_S
            in_lc = self.r2 >= 0
            if in_lc.any():
                tau = (self.t_s - self.lc_t0) / self.lc_T
                self.d = np.where(in_lc, self.lc_d0 * (1.0 - _quintic(tau)), self.d)
                done = in_lc & (tau >= 1.0)
                self.r2[done] = -1
                self.d[done] = 0.0
                if done.any():
                    self._route_version += 1
        out_acc[:, -1] = out_acc[:, -2]
        return [
            SimResult(out_xy[a:b], out_h[a:b], out_v[a:b], out_lane[a:b], out_s[a:b], lc_step[a:b], lc_from[a:b],
                      lc_to[a:b], out_acc[a:b])
            for a, b in zip(self.bounds[:-1].tolist(), self.bounds[1:].tolist(), strict=True)
        ]
