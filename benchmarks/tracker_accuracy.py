"""Accuracy of the grasp tracker on synthetic motions: raw detections vs ``KalmanGraspTracker`` variants.

    .venv/bin/python benchmarks/tracker_accuracy.py [--episodes 10] [--hz 15] [--noise 0.003]

One grasp per episode moves along a known trajectory (world frame, m, s); each frame (``hz`` with +-10 % jitter
of the interval, so dt varies) reports it with 3 mm position noise per axis, 3 deg rotation noise and a random
180-degree jaw flip. 5 % of frames report an outlier instead (10-30 cm off, same rotation), and dropouts (each
frame starts one with probability 3 %, 3-8 frames long) report nothing.

Motions: ``constant`` (0.15 m/s straight), ``stop-and-go`` (0.15 m/s for 1 s, stop 1 s, ...; instant velocity
steps), ``curved`` (an arc of radius 0.3 m at 0.15 m/s; the grasp turns with the heading), ``handover`` (0.5 s
still, a minimum-jerk reach of 0.4 m in 1.5 s, then a hold with 0.5 mm tremor at 9 Hz and 2 mm sway at 0.3 Hz).

Rows: ``raw`` (every detection, outliers included; velocity = finite difference of consecutive detections,
compared with the true velocity at the later frame), ``raw inliers`` (the same without outlier frames: what an
oracle outlier filter would give), then the tracker with its motion models. A tracker's estimate on a frame is
the confirmed track nearest the truth (within 5 cm) after that frame's update, dropout frames included (the
track's prediction). coverage: frames with an estimate; id switches: changes of that track's id, summed over
episodes. Seeded (numpy Generator per episode): the numbers repeat exactly.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from dyngrasp.tracking import Candidate, KalmanGraspTracker, TrackerOptions

DURATION = 5.0  # s per episode
NOISE = 0.003  # m per axis
ROT_NOISE_DEG = 3.0
OUTLIER_RATE = 0.05
DROPOUT_START = 0.03
MATCH = 0.05  # m

Motion = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]  # t -> position, velocity, rotation
_R0 = Rotation.from_euler("y", 90, degrees=True).as_matrix()  # approach pointing down (-z)


def constant(t: float):
    v = np.array([0.0, 0.15, 0.0])
    return np.array([0.5, -0.35, 0.1]) + v * t, v, _R0


def stop_and_go(t: float):
    v, period = 0.15, 1.0
    k, r = divmod(t, 2 * period)
    moving = r < period
    y = -0.35 + v * (k * period + min(r, period))
    return np.array([0.5, y, 0.1]), np.array([0.0, v if moving else 0.0, 0.0]), _R0


def curved(t: float):
    radius, speed = 0.3, 0.15
    w = speed / radius
    a = w * t - np.pi / 2
    p = np.array([0.3 + radius * np.cos(a), radius * np.sin(a), 0.1])
    v = speed * np.array([-np.sin(a), np.cos(a), 0.0])
    return p, v, Rotation.from_euler("z", w * t).as_matrix() @ _R0


def handover(t: float):
    start, end = np.array([0.7, -0.3, 0.3]), np.array([0.45, 0.0, 0.4])
    t0, T = 0.5, 1.5
    s = np.clip((t - t0) / T, 0.0, 1.0)
    pos = start + (end - start) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    vel = (end - start) * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T if 0.0 < s < 1.0 else np.zeros(3)
    if t > t0 + T:  # hold: tremor (9 Hz, 0.5 mm) and sway (0.3 Hz, 2 mm)
        h = t - t0 - T
        d = np.array([1.0, 0.6, 0.3])
        pos = pos + d / np.linalg.norm(d) * (0.0005 * np.sin(2 * np.pi * 9 * h) + 0.002 * np.sin(2 * np.pi * 0.3 * h))
        vel = vel + d / np.linalg.norm(d) * (0.0005 * 2 * np.pi * 9 * np.cos(2 * np.pi * 9 * h)
                                             + 0.002 * 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * h))
    return pos, vel, Rotation.from_euler("x", 90, degrees=True).as_matrix() @ _R0


MOTIONS: dict[str, Motion] = {"constant": constant, "stop-and-go": stop_and_go, "curved": curved,
                              "handover": handover}


def episode(motion: Motion, rng: np.random.Generator, hz: float, noise: float = NOISE):
    """Frames of one episode: list of (t, true position, true velocity, candidates, outlier flag); ``noise``: m
    per axis."""
    frames, t, dropout = [], 0.0, 0
    while t <= DURATION:
        p, v, R = motion(t)
        cands, outlier = [], False
        if dropout > 0:
            dropout -= 1
        elif rng.random() < DROPOUT_START:
            dropout = int(rng.integers(3, 9)) - 1
        else:
            rot = Rotation.from_rotvec(rng.normal(0, np.deg2rad(ROT_NOISE_DEG), 3)).as_matrix() @ R
            if rng.random() < 0.5:
                rot = rot * np.array([1.0, -1.0, -1.0])
            z = p + rng.normal(0, noise, 3)
            if rng.random() < OUTLIER_RATE:
                d = rng.normal(size=3)
                z = p + d / np.linalg.norm(d) * rng.uniform(0.10, 0.30)
                outlier = True
            cands = [Candidate(z, rot, 0.04, 0.8, t)]
        frames.append((t, p, v, cands, outlier))
        t += rng.uniform(0.9, 1.1) / hz
    return frames


def evaluate_raw(frames, inliers_only: bool):
    pos_err, vel_err, last, n = [], [], None, 0
    for t, p, v, cands, outlier in frames:
        if not cands or (inliers_only and outlier):
            continue
        n += 1
        z = cands[0].position
        pos_err.append(np.linalg.norm(z - p))
        if last is not None:
            vel_err.append(np.linalg.norm((z - last[1]) / (t - last[0]) - v))
        last = (t, z)
    return pos_err, vel_err, n, 0


def evaluate_tracker(frames, options: TrackerOptions):
    tracker = KalmanGraspTracker(options)
    pos_err, vel_err, n, switches, last_id = [], [], 0, 0, None
    for t, p, v, cands, _ in frames:
        tracks = tracker.update(cands, t)
        if not tracks:
            continue
        d = [np.linalg.norm(tr.position - p) for tr in tracks]
        k = int(np.argmin(d))
        if d[k] > MATCH:
            continue
        n += 1
        pos_err.append(d[k])
        vel_err.append(np.linalg.norm(tracks[k].velocity - v))
        if last_id is not None and tracks[k].id != last_id:
            switches += 1
        last_id = tracks[k].id
    return pos_err, vel_err, n, switches


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--hz", type=float, default=15.0)
    ap.add_argument("--noise", type=float, default=NOISE, help="m per axis of the detections (default 3 mm)")
    args = ap.parse_args()
    from policies.closed_loop import TRACKER_DEFAULTS

    noise = args.noise
    methods = [("raw", None), ("raw inliers", None),
               ("kalman cv", TrackerOptions(models=("cv",), measurement_noise=noise)),
               ("kalman cv+hold", TrackerOptions(models=("cv", "hold"), measurement_noise=noise)),
               ("kalman imm", TrackerOptions(measurement_noise=noise)),
               ("closed loop's", TrackerOptions(**TRACKER_DEFAULTS))]  # cv + maneuver, 10 mm: RNGNet's scatter
    t0 = time.perf_counter()
    print(f"{args.episodes} episodes x {DURATION:.0f} s per motion at {args.hz:g} Hz (+-10 % jitter); noise "
          f"{noise * 1e3:.0f} mm, {OUTLIER_RATE:.0%} outliers, dropouts; RMSE over frames with an estimate")
    print(f"{'motion':<12} {'method':<15} {'pos RMSE mm':>11} {'vel RMSE mm/s':>13} {'coverage':>8} "
          f"{'id switches':>11}")
    for m, (name, motion) in enumerate(MOTIONS.items()):
        eps = [episode(motion, np.random.default_rng([7, m, i]), args.hz, noise) for i in range(args.episodes)]
        total = sum(len(f) for f in eps)
        for label, opts in methods:
            pe, ve, n, sw = [], [], 0, 0
            for frames in eps:
                if opts is None:
                    a, b, c, d = evaluate_raw(frames, inliers_only=label == "raw inliers")
                else:
                    a, b, c, d = evaluate_tracker(frames, opts)
                pe += a
                ve += b
                n += c
                sw += d
            rmse_p = np.sqrt(np.mean(np.square(pe))) * 1e3
            rmse_v = np.sqrt(np.mean(np.square(ve))) * 1e3
            sws = "-" if opts is None else str(sw)
            print(f"{name:<12} {label:<15} {rmse_p:>11.1f} {rmse_v:>13.1f} {n / total:>8.1%} {sws:>11}")
    print(f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
