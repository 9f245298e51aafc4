"""Camera trajectories of the synthetic scenes, and the VIO-like drift of the odometry poses.

The camera walks one loop around the middle of the room at 1.2-1.7 m and looks at a point on the
furniture line along the walls that sweeps from straight ahead of it (the nearest wall, close-up)
to across the room (the far wall, with the middle of the room in the foreground), with handheld
jitter on top. Over a loop every wall is seen close and far, from several positions.
"""

from __future__ import annotations

import numpy as np

from gsg_core.geometry import look_at_np

HEIGHT_RANGE = (1.2, 1.7)
MAX_PITCH = np.deg2rad(45.0)


def _smooth_noise(
    n: int,
    rng: np.random.Generator,
    amplitude: float,
    waves: int = 4,
    cycles: tuple[float, float] = (1.5, 6.0),
) -> np.ndarray:
    """[n] smooth pseudo-random signal (a sum of sinusoids) with peak about ``amplitude``."""
    s = np.arange(n) / max(n, 1)
    out = np.zeros(n)
    for _ in range(waves):
        f = rng.uniform(*cycles)
        out += np.sin(2 * np.pi * f * s + rng.uniform(0, 2 * np.pi))
    return out * amplitude / np.sqrt(waves)


def loop_trajectory(
    room_size: np.ndarray,
    n: int,
    rng: np.random.Generator,
    *,
    reverse: bool = False,
    margin: float = 0.95,
    sweeps: float = 2.0,
) -> np.ndarray:
    """[n,4,4] camera-to-world poses (OpenCV camera, world z up) of one handheld loop."""
    sx, sy = float(room_size[0]), float(room_size[1])
    ax, ay = max(sx / 2 - margin, 0.3), max(sy / 2 - margin, 0.3)
    tx, ty = sx / 2 - 0.1, sy / 2 - 0.1  # the camera looks at the walls' foot, over the furniture
    s = np.arange(n) / max(n, 1)
    sign = -1.0 if reverse else 1.0
    theta = rng.uniform(0, 2 * np.pi) + sign * 2 * np.pi * s
    lo, hi = HEIGHT_RANGE
    mid, amp = (lo + hi) / 2, (hi - lo) / 2 - 0.04
    height = mid + amp * np.sin(2 * np.pi * rng.uniform(1.5, 2.5) * s + rng.uniform(0, 2 * np.pi))
    height = np.clip(height + _smooth_noise(n, rng, 0.015, cycles=(4, 12)), lo, hi)
    # a rounded rectangle (superellipse of degree 4) gets closer to the corners than an ellipse;
    # it is walked at constant speed (resampled by arc length)
    dense = np.linspace(0, 2 * np.pi, 4001)
    c, sn = np.cos(dense), np.sin(dense)
    curve = np.stack(
        [ax * np.sign(c) * np.sqrt(np.abs(c)), ay * np.sign(sn) * np.sqrt(np.abs(sn))], 1
    )
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
    frac = (theta - theta[0]) / (2 * np.pi) + (theta[0] % (2 * np.pi)) / (2 * np.pi)
    pos_arc = (frac % 1.0) * arc[-1]
    px = np.interp(pos_arc, arc, curve[:, 0]) + _smooth_noise(n, rng, 0.03, cycles=(3, 9))
    py = np.interp(pos_arc, arc, curve[:, 1]) + _smooth_noise(n, rng, 0.03, cycles=(3, 9))
    # look-around: the target's angle leads the camera's by ~10 deg (the wall beside it, close-up)
    # to ~170 deg (across the room); the profile lingers near the close-up end
    phase = rng.uniform(0, 2 * np.pi)
    g = ((1.0 - np.cos(2 * np.pi * sweeps * s + phase)) / 2) ** 1.5
    delta = np.deg2rad(10.0) + np.deg2rad(160.0) * g
    target_ang = theta + sign * delta + _smooth_noise(n, rng, np.deg2rad(4.0), cycles=(5, 15))
    tgt_z = 0.65 + 0.2 * np.sin(2 * np.pi * rng.uniform(2, 4) * s + rng.uniform(0, 2 * np.pi))
    roll = _smooth_noise(n, rng, np.deg2rad(2.5), cycles=(3, 10))
    poses = np.empty((n, 4, 4))
    for i in range(n):
        eye = np.array([px[i], py[i], height[i]])
        target = np.array([tx * np.cos(target_ang[i]), ty * np.sin(target_ang[i]), tgt_z[i]])
        # never steeper than MAX_PITCH down: raise the target if it is too close below
        horiz = np.linalg.norm(target[:2] - eye[:2])
        target[2] = max(target[2], eye[2] - horiz * np.tan(MAX_PITCH))
        T = look_at_np(eye, target)
        c, sn = np.cos(roll[i]), np.sin(roll[i])
        T[:3, :3] = T[:3, :3] @ np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        poses[i] = T
    return poses


def _rotvec_to_mat(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def vio_drift(
    gt: np.ndarray, rng: np.random.Generator, trans_rms: float, rot_rms: float, jitter: float
) -> np.ndarray:
    """Odometry-like poses [N,4,4] from true poses: a smooth drift that grows from zero (a random
    walk, low-pass filtered, scaled so its RMS over the sequence is ``trans_rms`` metres and
    ``rot_rms`` radians) plus white ``jitter`` metres per frame. The rotation drift turns the camera
    about its own centre, so position and orientation errors are independent."""
    n = len(gt)
    out = gt.copy()
    if n == 0:
        return out

    def walk(dim: int, rms: float) -> np.ndarray:
        if rms <= 0:
            return np.zeros((n, dim))
        steps = rng.normal(size=(n, dim))
        k = max(n // 10, 1)
        kernel = np.ones(k) / k
        steps = np.stack([np.convolve(steps[:, j], kernel, mode="same") for j in range(dim)], 1)
        w = np.cumsum(steps, 0)
        w -= w[0]
        r = np.sqrt((w**2).sum(1).mean())
        return w * (rms / r) if r > 0 else w

    dt = walk(3, trans_rms)
    dr = walk(3, rot_rms)
    if jitter > 0:
        dt = dt + rng.normal(scale=jitter / np.sqrt(3), size=(n, 3))
    for i in range(n):
        out[i, :3, :3] = _rotvec_to_mat(dr[i]) @ gt[i, :3, :3]
        out[i, :3, 3] = gt[i, :3, 3] + dt[i]
    return out
