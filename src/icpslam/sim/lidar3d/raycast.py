"""The ray caster: one sweep of a sensor along a trajectory through a world, with returns, noise and labels.

For each primitive within range, the rays whose (azimuth, elevation) grid cell can see its bounding cylinder form a
window; only those (ray, primitive) pairs are intersected in closed form. The terrain z = h(x, y) is hit at the
root of f(r) = o_z + r d_z - h(o_xy + r d_xy), found by Newton's method from the tangent plane under the sensor.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.lidar import LidarScan
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.sim.lidar3d.labels import GROUND_REFLECTIVITY_LUT
from icpslam.sim.lidar3d.sensor import SensorModel
from icpslam.sim.lidar3d.trajectory import VehicleTrajectory
from icpslam.sim.lidar3d.world import LidarWorld

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def _window_pairs(
    ring_lo: IntArray, ring_hi: IntArray, col_lo: IntArray, n_col: IntArray, columns: int
) -> tuple[IntArray, IntArray]:
    """(primitive, ray) pairs for rectangular ray windows [ring_lo, ring_hi) x [col_lo, col_lo + n_col) mod columns."""
    n_ring = np.maximum(ring_hi - ring_lo, 0)
    counts = n_ring * n_col
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    obj = np.repeat(np.arange(counts.size), counts)
    start = np.cumsum(counts) - counts
    k = np.arange(total) - start[obj]
    nc = n_col[obj]
    ring = ring_lo[obj] + k // nc
    col = np.mod(col_lo[obj] + k % nc, columns)
    return obj, ring * columns + col


@dataclass(frozen=True)
class _SweepGeometry:
    """Everything ray casting needs about one sweep: per-column poses and world-frame rays."""

    origins: FloatArray  # (columns, 3)
    dirs: FloatArray  # (rings * columns, 3) world frame
    T_stamp: FloatArray  # (4, 4)
    margin_t: float  # max sensor displacement from the stamp pose during the sweep (m)
    margin_a: float  # tilt + max rotation from the stamp pose during the sweep (rad)


@dataclass(frozen=True)
class SimFrame:
    """One simulated sweep with its ground truth.

    ``scan.points`` are the raw (distorted) points, each in the sensor frame at its own firing time, with
    ``scan.times`` relative to ``scan.stamp`` and ``scan.T_world_lidar`` the true pose at the stamp.
    ``points_undistorted`` are the same measurements expressed in the sensor frame at the stamp (what a perfect
    deskew produces), ``points_world`` the noise-free hit points in the world, ``hit_id`` the primitive hit.
    """

    scan: LidarScan
    points_undistorted: FloatArray
    points_world: FloatArray
    hit_id: NDArray[np.int32]
    ranges_true: FloatArray
    timing_ms: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


class LidarSimulator:
    """Casts a sensor's sweeps through a world along a trajectory. ``frame(k)`` is reproducible on its own."""

    def __init__(
        self, world: LidarWorld, trajectory: VehicleTrajectory, sensor: SensorModel, rng: np.random.Generator
    ) -> None:
        self.world = world
        self.trajectory = trajectory
        self.sensor = sensor
        self._seed = int(rng.integers(0, 2**63 - 1))
        D = sensor.directions()  # (rings, columns, 3)
        self._dirs_s = D.reshape(-1, 3)
        self._dirs_cols = np.ascontiguousarray(D.transpose(1, 2, 0))  # (columns, 3, rings)
        self._col = np.tile(np.arange(sensor.columns), sensor.rings)  # column of each ray (ring-major order)
        self._ring = np.repeat(np.arange(sensor.rings), sensor.columns)
        self._elev = sensor.elevations()
        self._az = sensor.azimuths()
        self._offsets = sensor.column_offsets()
        self._shift = -float(self._offsets[0])  # stamp - sweep start
        self._cone = sensor.in_cone()  # rays that can return (None: all)

    @property
    def n_frames(self) -> int:
        """Whole sweeps that fit in the trajectory's duration."""
        return max(0, math.floor((self.trajectory.duration - self.sensor.period) * self.sensor.rate_hz) + 1)

    def stamp(self, k: int) -> float:
        return k * self.sensor.period + self._shift

    def ground_truth(self, frames: range | None = None) -> FloatArray:
        ks = np.arange(self.n_frames) if frames is None else np.asarray(list(frames))
        return self.trajectory.poses_at(np.asarray(ks * self.sensor.period + self._shift, dtype=float))

    def _geometry(self, stamp: float) -> _SweepGeometry:
        T_cols = self.trajectory.poses_at(stamp + self._offsets)
        T_s = self.trajectory.poses_at(np.array([stamp]))[0]
        R = T_cols[:, :3, :3]
        # (columns, 3, 3) @ (columns, 3, rings): batched small matrix products, then back to ring-major rays.
        dirs = np.matmul(R, self._dirs_cols).transpose(2, 0, 1).reshape(-1, 3)
        origins = T_cols[:, :3, 3]
        margin_t = float(np.linalg.norm(origins - T_s[:3, 3], axis=1).max())
        rel = np.einsum("ji,cjk->cik", T_s[:3, :3], R)
        rot = float(se3.rotation_angle(rel).max())
        tilt = float(np.arccos(np.clip(T_s[2, 2], -1, 1)))
        return _SweepGeometry(origins, dirs, T_s, margin_t, tilt + rot + 1e-3)

    def _windows(
        self, geo: _SweepGeometry, cxy: FloatArray, r_xy: FloatArray, zb: FloatArray, zt: FloatArray
    ) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        """Ray windows (ring range, column range) that can see each bounding cylinder (centre, radius, z range)."""
        s = self.sensor
        o = geo.T_stamp[:3, 3]
        fwd = geo.T_stamp[:3, 0]
        yaw = math.atan2(fwd[1], fwd[0])
        R_eff = r_xy + geo.margin_t
        rel = cxy - o[:2]
        d_xy = np.hypot(rel[:, 0], rel[:, 1])
        az_c = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
        inside = d_xy <= R_eff + 0.05
        half_az = np.where(inside, np.pi, np.arcsin(np.clip(R_eff / np.maximum(d_xy, 1e-9), 0, 1)))
        d_min = np.maximum(d_xy - R_eff, 0.05)
        d_max = d_xy + R_eff
        lo_z = zb - o[2] - geo.margin_t
        hi_z = zt - o[2] + geo.margin_t
        el_hi = np.arctan2(hi_z, np.where(hi_z > 0, d_min, d_max))
        el_lo = np.arctan2(lo_z, np.where(lo_z < 0, d_min, d_max))
        ma = geo.margin_a
        el_abs = max(abs(float(self._elev[0])), abs(float(self._elev[-1])))
        half_az = np.minimum(half_az + ma / math.cos(min(el_abs + ma, 1.5)), np.pi)
        ring_lo = np.searchsorted(self._elev, el_lo - ma, side="left")
        ring_hi = np.searchsorted(self._elev, el_hi + ma, side="right")
        cols = s.columns
        step = 2 * np.pi / cols
        az0 = math.radians(s.start_azimuth_deg)
        if s.clockwise:  # column c looks at az0 - c * step
            c_start = np.floor((az0 - (az_c + half_az)) / step).astype(np.intp)
        else:
            c_start = np.floor((az_c - half_az - az0) / step).astype(np.intp)
        n_col = np.minimum(np.ceil(2 * half_az / step).astype(np.intp) + 2, cols)
        full = half_az >= np.pi - 1e-9
        c_start = np.where(full, 0, np.mod(c_start, cols))
        n_col = np.where(full, cols, n_col)
        return ring_lo.astype(np.intp), ring_hi.astype(np.intp), c_start, n_col

    def _in_view(self, obj: IntArray, ray: IntArray) -> tuple[IntArray, IntArray]:
        """The (primitive, ray) pairs whose ray can return (all of them without a cone)."""
        if self._cone is None or ray.size == 0:
            return obj, ray
        keep = self._cone[ray]
        return obj[keep], ray[keep]

    def _cast_objects(
        self, geo: _SweepGeometry, rng: np.random.Generator, best: FloatArray, best_id: NDArray[np.int32],
        best_cos: FloatArray, counts: dict[str, int],
    ) -> None:  # fmt: skip
        """Intersect the rays with every primitive in range, keeping the nearest hit per ray (in place).

        Each (ray, primitive) pair is solved in closed form on component arrays: slabs in the box frame for
        boxes, the quadratic of the circle plus the top cap for cylinders, the unit-sphere quadratic in scaled
        coordinates for ellipsoids.
        """
        w = self.world
        cols = self.sensor.columns
        o = geo.T_stamp[:3, 3]
        reach = self.sensor.range_max + geo.margin_t
        nb, nc = len(w.boxes), len(w.cylinders)
        pairs_total = 0
        eps = 1e-6
        OX, OY, OZ = geo.origins[:, 0].copy(), geo.origins[:, 1].copy(), geo.origins[:, 2].copy()
        DX, DY, DZ = geo.dirs[:, 0].copy(), geo.dirs[:, 1].copy(), geo.dirs[:, 2].copy()
        col_of = self._col

        def rays_of(ray: IntArray) -> tuple[FloatArray, ...]:
            c = col_of[ray]
            return OX[c], OY[c], OZ[c], DX[ray], DY[ray], DZ[ray]

        def commit(obj_ids: IntArray, ray: IntArray, t: FloatArray, cosv: FloatArray) -> None:
            # Keep pairs nearer than the running best, reduce per ray, then record the winners.
            near = t < best[ray]
            ray, t, cosv, obj_ids = ray[near], t[near], cosv[near], obj_ids[near]
            np.minimum.at(best, ray, t)
            win = t == best[ray]
            best_id[ray[win]] = obj_ids[win]
            best_cos[ray[win]] = cosv[win]

        # ---- boxes
        idx = w.near("box", o[:2], reach)
        if idx.size:
            b = w.boxes
            c, h = b.center[idx], b.half[idx]
            rl, rh, c0, ncol = self._windows(
                geo, c[:, :2], np.hypot(h[:, 0], h[:, 1]), c[:, 2] - h[:, 2], c[:, 2] + h[:, 2]
            )
            obj, ray = self._in_view(*_window_pairs(rl, rh, c0, ncol, cols))
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                cyaw, syaw = np.cos(b.yaw[idx])[obj], np.sin(b.yaw[idx])[obj]
                px, py, pz = ox - c[obj, 0], oy - c[obj, 1], oz - c[obj, 2]
                lx, ly = cyaw * px + syaw * py, -syaw * px + cyaw * py
                ux, uy = cyaw * dx + syaw * dy, -syaw * dx + cyaw * dy
                tn, tf = [], []
                with np.errstate(divide="ignore", invalid="ignore"):
                    for lo, u, hh in ((lx, ux, h[obj, 0]), (ly, uy, h[obj, 1]), (pz, dz, h[obj, 2])):
                        t1 = (-hh - lo) / u
                        t2 = (hh - lo) / u
                        tn.append(np.fmin(t1, t2))  # fmin/fmax ignore the NaN of 0/0 (ray in a slab plane)
                        tf.append(np.fmax(t1, t2))
                t_in = np.fmax(np.fmax(tn[0], tn[1]), tn[2])
                t_out = np.fmin(np.fmin(tf[0], tf[1]), tf[2])
                ok = (t_in <= t_out) & (t_in > eps)
                t = np.where(ok, t_in, np.inf)
                # incidence: the direction component along the entry face's normal
                cosv = np.where(t_in == tn[0], np.abs(ux), np.where(t_in == tn[1], np.abs(uy), np.abs(dz)))
                commit(idx[obj], ray, t, cosv)
        # ---- cylinders
        idx = w.near("cyl", o[:2], reach)
        if idx.size:
            cyl = w.cylinders
            rl, rh, c0, ncol = self._windows(geo, cyl.xy[idx], cyl.radius[idx], cyl.z0[idx], cyl.z1[idx])
            obj, ray = self._in_view(*_window_pairs(rl, rh, c0, ncol, cols))
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                px = ox - cyl.xy[idx, 0][obj]
                py = oy - cyl.xy[idx, 1][obj]
                r = cyl.radius[idx][obj]
                z0, z1 = cyl.z0[idx][obj], cyl.z1[idx][obj]
                a = dx * dx + dy * dy
                bq = px * dx + py * dy
                cq = px * px + py * py - r * r
                disc = bq * bq - a * cq
                with np.errstate(invalid="ignore", divide="ignore"):
                    ts = (-bq - np.sqrt(disc)) / a
                    tc = (z1 - oz) / dz
                z = oz + ts * dz
                side = (disc > 0) & (a > 1e-12) & (ts > eps) & (z >= z0) & (z <= z1)
                t_side = np.where(side, ts, np.inf)
                qx = px + tc * dx
                qy = py + tc * dy
                cap = (dz < 0) & (tc > eps) & (qx * qx + qy * qy <= r * r)
                t_cap = np.where(cap, tc, np.inf)
                t = np.minimum(t_side, t_cap)
                with np.errstate(invalid="ignore"):
                    cos_side = np.abs((px + ts * dx) * dx + (py + ts * dy) * dy) / r
                cosv = np.where(t_cap < t_side, np.abs(dz), cos_side)
                commit(idx[obj] + nb, ray, t, cosv)
        # ---- ellipsoids
        idx = w.near("ell", o[:2], reach)
        if idx.size:
            e = w.ellipsoids
            c, sm = e.center[idx], e.semi[idx]
            rl, rh, c0, ncol = self._windows(
                geo, c[:, :2], sm[:, :2].max(axis=1), c[:, 2] - sm[:, 2], c[:, 2] + sm[:, 2]
            )
            obj, ray = self._in_view(*_window_pairs(rl, rh, c0, ncol, cols))
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                sx, sy, sz = sm[obj, 0], sm[obj, 1], sm[obj, 2]
                qx, qy, qz = (ox - c[obj, 0]) / sx, (oy - c[obj, 1]) / sy, (oz - c[obj, 2]) / sz
                vx, vy, vz = dx / sx, dy / sy, dz / sz
                a = vx * vx + vy * vy + vz * vz
                bq = qx * vx + qy * vy + qz * vz
                cq = qx * qx + qy * qy + qz * qz - 1.0
                disc = bq * bq - a * cq
                with np.errstate(invalid="ignore"):
                    t = (-bq - np.sqrt(disc)) / a
                ok = (disc > 0) & (t > eps) & (rng.random(t.size) >= e.porosity[idx][obj])
                t = np.where(ok, t, np.inf)
                tq = np.where(ok, t, 0.0)
                # normal: gradient of |q|^2 in world units, (q / s) at the hit
                nx, ny, nz = (qx + tq * vx) / sx, (qy + tq * vy) / sy, (qz + tq * vz) / sz
                nn = np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                cosv = np.abs(nx * dx + ny * dy + nz * dz) / nn
                commit(idx[obj] + nb + nc, ray, t, cosv)
        counts["pairs_tested"] = int(pairs_total)

    def _cast_ground(
        self, geo: _SweepGeometry, best: FloatArray, best_id: NDArray[np.int32], best_cos: FloatArray,
        counts: dict[str, int],
    ) -> None:  # fmt: skip
        """Terrain hits, the first root of f(r) = o_z + r d_z - h(o_xy + r d_xy), in two stages.

        1. Newton's method on the smooth relief only, from the tangent plane under each column.
        2. The roughness moves the root by at most A / |f'| (A = total roughness amplitude): sample f over that
           bracket, keep the first sign change and refine it by regula falsi (Illinois variant).
        Rays whose smooth f' is not negative (looking up the local slope) or without a sign change get no
        ground hit; they are counted in ``ground_not_converged``.
        """
        o_s = geo.T_stamp[:3, 3]
        terr = self.world.terrain.local(float(o_s[0]), float(o_s[1]))
        O = geo.origins - np.array([o_s[0], o_s[1], 0.0])  # horizontal coordinates relative to the sensor
        h0, gx0, gy0 = terr.height_and_gradient(O[:, 0], O[:, 1], smooth=True)
        col = self._col
        D = geo.dirs
        denom = gx0[col] * D[:, 0] + gy0[col] * D[:, 1] - D[:, 2]
        looks_down = denom > 1e-4
        cand = np.flatnonzero(looks_down if self._cone is None else looks_down & self._cone)
        r = (O[col[cand], 2] - h0[col[cand]]) / denom[cand]
        reach = self.sensor.range_max * 1.05
        keep = (r > 0) & (r < reach * 1.5)
        cand, r = cand[keep], r[keep]
        oc = O[col[cand]]
        dc = D[cand]
        n0 = cand.size

        def f_of(
            rr: FloatArray, o: FloatArray, d: FloatArray, smooth: bool, grad: bool = True
        ) -> tuple[FloatArray, FloatArray]:
            x = o[:, 0] + rr * d[:, 0]
            y = o[:, 1] + rr * d[:, 1]
            z, gx, gy = terr.height_and_gradient(x, y, smooth=smooth, gradient=grad)
            fv = o[:, 2] + rr * d[:, 2] - z
            return fv, (d[:, 2] - gx * d[:, 0] - gy * d[:, 1]) if grad else fv

        # Stage 1: Newton on the smooth relief, iterating only on the rays not yet converged.
        ok = np.ones(n0, dtype=bool)
        fp = np.full(n0, -1.0)
        active = np.arange(n0)
        for _ in range(10):
            fv, fpa = f_of(r[active], oc[active], dc[active], smooth=True)
            fp[active] = fpa
            bad = fpa >= -1e-4
            ok[active[bad]] = False
            step = np.where(bad, 0.0, fv / np.where(bad, -1.0, fpa))
            r[active] -= np.clip(step, -30.0, 30.0)
            active = active[(np.abs(step) > 1e-5) & ~bad]
            if active.size == 0:
                break
        ok &= (r > 0) & (r < reach)
        cand, r, oc, dc, fp = cand[ok], r[ok], oc[ok], dc[ok], fp[ok]
        t_all = self.world.terrain
        rough = float(np.abs(t_all.amp[t_all.n_smooth :]).sum())
        if rough > 0:
            # Stage 2: bracket of the rough root, first sign change, regula falsi (Illinois).
            half = 1.5 * rough / np.abs(fp) + 1e-3
            lo = np.maximum(r - half, 1e-3)
            hi = r + half
            m = 7
            grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, m)[None, :]
            fg = np.empty_like(grid)
            for k in range(m):
                fg[:, k] = f_of(grid[:, k], oc, dc, smooth=False, grad=False)[0]
            below = fg < 0
            first = np.argmax(below, axis=1)
            found = below.any(axis=1) & (first > 0)
            idx = np.flatnonzero(found)
            a = grid[idx, first[idx] - 1]
            b = grid[idx, first[idx]]
            fa = fg[idx, first[idx] - 1]
            fb = fg[idx, first[idx]]
            cand, oc, dc = cand[idx], oc[idx], dc[idx]
            side = np.zeros(idx.size, dtype=np.int8)
            c = a.copy()
            active = np.arange(idx.size)
            for _ in range(16):
                aa, bb, fa_, fb_ = a[active], b[active], fa[active], fb[active]
                cc = (aa * fb_ - bb * fa_) / (fb_ - fa_)
                fc = f_of(cc, oc[active], dc[active], smooth=False, grad=False)[0]
                above = fc > 0  # root in [c, b]
                sd = side[active]
                a[active] = np.where(above, cc, aa)
                fa[active] = np.where(above, fc, fa_)
                b[active] = np.where(above, bb, cc)
                fb[active] = np.where(above, fb_, fc)
                # Illinois: halve the stale end's value when the same end moves twice in a row.
                fb[active] = np.where(above & (sd == 1), fb[active] * 0.5, fb[active])
                fa[active] = np.where(~above & (sd == -1), fa[active] * 0.5, fa[active])
                side[active] = np.where(above, 1, -1)
                c[active] = cc
                active = active[np.abs(fc) >= 1e-7]
                if active.size == 0:
                    break
            r = c
        fv, _ = f_of(r, oc, dc, smooth=False, grad=False)
        good = (np.abs(fv) < 1e-5) & (r > 0) & (r < reach)
        counts["ground_not_converged"] = int(n0 - np.count_nonzero(good))
        cand, r, oc, dc = cand[good], r[good], oc[good], dc[good]
        x = oc[:, 0] + r * dc[:, 0]
        y = oc[:, 1] + r * dc[:, 1]
        _, gx, gy = terr.height_and_gradient(x, y)
        nrm = np.column_stack([-gx, -gy, np.ones_like(gx)])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        cosv = np.abs(nrm[:, 0] * dc[:, 0] + nrm[:, 1] * dc[:, 1] + nrm[:, 2] * dc[:, 2])
        better = r < best[cand]
        c_idx = cand[better]
        best[c_idx] = r[better]
        best_id[c_idx] = -1
        best_cos[c_idx] = cosv[better]

    def frame(self, k: int) -> SimFrame:
        """Simulate sweep ``k`` (0-based); the same k always gives the same frame."""
        if not 0 <= k < max(self.n_frames, 1):
            raise InputError(f"frame {k} outside 0..{self.n_frames - 1}")
        rng = np.random.default_rng([self._seed, k])
        s = self.sensor
        timing: dict[str, float] = {}
        counts: dict[str, int] = {}
        t0 = time.perf_counter()
        stamp = self.stamp(k)
        geo = self._geometry(stamp)
        n_rays = s.rings * s.columns
        best = np.full(n_rays, np.inf)
        best_id = np.full(n_rays, -2, dtype=np.int32)
        best_cos = np.zeros(n_rays)
        t1 = time.perf_counter()
        self._cast_objects(geo, rng, best, best_id, best_cos, counts)
        t2 = time.perf_counter()
        self._cast_ground(geo, best, best_id, best_cos, counts)
        t3 = time.perf_counter()
        # ---- sensor effects
        col, ring = self._col, self._ring
        hit = np.isfinite(best)
        ids = np.flatnonzero(hit)
        r_true = best[ids]
        hid = best_id[ids]
        cosv = best_cos[ids]
        cid = col[ids]
        O = np.take(geo.origins, cid, axis=0)
        Dw = np.take(geo.dirs, ids, axis=0)
        P_world = O + r_true[:, None] * Dw
        labels = self.world.labels_of(hid, P_world)
        refl = np.empty(ids.size)
        nb, nc = len(self.world.boxes), len(self.world.cylinders)
        g = hid < 0
        refl[g] = GROUND_REFLECTIVITY_LUT[labels[g]]
        m = (hid >= 0) & (hid < nb)
        refl[m] = self.world.boxes.reflectivity[hid[m]]
        m = (hid >= nb) & (hid < nb + nc)
        refl[m] = self.world.cylinders.reflectivity[hid[m] - nb]
        m = hid >= nb + nc
        refl[m] = self.world.ellipsoids.reflectivity[hid[m] - nb - nc]
        r_max = s.range_max * np.sqrt(np.minimum(refl / s.reflectivity_ref, 1.0))
        valid = (r_true >= s.range_min) & (r_true <= r_max) & (cosv >= s.grazing_cos_min)
        counts["rays"] = n_rays
        counts["hits"] = int(ids.size)
        counts["out_of_range_or_grazing"] = int(ids.size - np.count_nonzero(valid))
        drop = rng.random(ids.size) < s.dropout_prob
        counts["dropouts"] = int(np.count_nonzero(valid & drop))
        valid &= ~drop
        ids, hid, labels, cid = ids[valid], hid[valid], labels[valid], cid[valid]
        r_true, cosv, refl, P_world = r_true[valid], cosv[valid], refl[valid], P_world[valid]
        O, Dw = O[valid], Dw[valid]
        r_meas = r_true + rng.normal(0.0, s.range_noise_std, r_true.size) if s.range_noise_std > 0 else r_true
        pts = r_meas[:, None] * np.take(self._dirs_s, ids, axis=0)
        P_meas_world = O + r_meas[:, None] * Dw
        T_inv = se3.inverse(geo.T_stamp)
        undist = P_meas_world @ T_inv[:3, :3].T + T_inv[:3, 3]
        intensity = np.clip(refl * cosv + rng.normal(0, s.intensity_noise_std, refl.size), 0.0, 1.0)
        instance = np.where(hid >= 0, (hid + 1) % 65536, 0).astype(np.uint32)
        lab32 = labels.astype(np.uint32) | (instance << np.uint32(16))
        t4 = time.perf_counter()
        timing.update(
            geometry_ms=(t1 - t0) * 1e3,
            objects_ms=(t2 - t1) * 1e3,
            ground_ms=(t3 - t2) * 1e3,
            effects_ms=(t4 - t3) * 1e3,
            total_ms=(t4 - t0) * 1e3,
        )
        counts["points"] = int(ids.size)
        scan = LidarScan(
            points=pts,
            stamp=stamp,
            index=k,
            times=self._offsets[cid],
            intensity=intensity,
            ring=ring[ids].astype(np.int16),
            labels=lab32,
            T_world_lidar=geo.T_stamp.copy(),
            source=f"sim:{self.world.name}:{s.name}",
        )
        return SimFrame(scan, undist, P_world, hid.astype(np.int32), r_true, timing, counts)

    def frames(self, frames: range | None = None) -> Iterator[SimFrame]:
        for k in frames if frames is not None else range(self.n_frames):
            yield self.frame(k)
