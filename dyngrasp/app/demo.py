"""``dyngrasp demo``: the system at a glance, in a few minutes on 2 CPU cores.

1. The RGB-D closed loop (``closed_loop`` policy, its default options: the RNGNet detector) runs a couple of
   episodes on the conveyor and on the handover; each scene's episodes go to one MP4 (``OUT/<scene>.mp4``): the
   robot's camera view with the policy's overlay (the grasps of the latest detection, the tracked target and
   its predicted path over the next second, the phase, the sim time and the episode's outcome) beside the
   third-person view.
2. A plot of success rate (95 % Wilson intervals) against belt speed with the oracle tier and the RGB-D tier
   on one axis, read from recorded ``dyngrasp sweep --out`` result files (nothing is rerun):
   ``OUT/success_vs_speed.png``.

    dyngrasp demo --out out/demo [--episodes 2] [--scenes conveyor,handover] [--no-video]

The overlay comes from the policy's optional ``overlay()`` method (duck-typed; a policy without it gets the
labels only): ``{"candidates": (N, 3) world m, "target": (3,) world m or None, "path": (M, 3) world m,
"phase": str}``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import invert_transform, transform_points
from ..pointcloud import project
from .bench import BenchError, parse_overrides
from .io import write_json

__all__ = ["add_parser", "main", "demo_command", "SCENES", "DEFAULT_SWEEPS", "project_world", "draw_overlay",
           "side_by_side", "load_sweep", "sweep_label", "plot_success_vs_speed", "run_scene"]

SCENES = {"conveyor": "ConveyorGrasp-v0", "handover": "HandoverGrasp-v0"}
DEFAULT_SWEEPS = ("docs/benchmarks/data/feedback/speed_sweep_oracle.json",
                  "docs/benchmarks/data/feedback/speed_sweep_rgbd_all.json")
SPEED_PARAM = "conveyor.speed"
NEAR = 0.01  # m: camera-frame depth below which a point is not drawn (behind or at the camera)
HOLD_S = 1.0  # s of video the last frame of an episode is held with its outcome

# RGB colours of the overlay
CANDIDATE = (0, 220, 255)
TARGET = (255, 40, 40)
PATH = (255, 220, 0)
TEXT = (255, 255, 255)
BOX = (0, 0, 0)


# ----------------------------------------------------------------------------------------------- command line
def add_parser(sub: Any, _positive_int: Any) -> None:
    """Register ``demo`` on the main parser's sub-parsers (``_positive_int``: the CLI's argument type)."""
    p = sub.add_parser("demo", help="closed-loop RGB-D videos of the conveyor and the handover, and the plot of "
                                    "success against belt speed from recorded sweeps")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--episodes", type=_positive_int, default=2, help="episodes per scene (default 2)")
    p.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i (default 0)")
    p.add_argument("--scenes", default="conveyor,handover",
                   help=f"comma-separated scenes, of {', '.join(SCENES)} (default conveyor,handover)")
    p.add_argument("--sweeps", nargs="+", default=list(DEFAULT_SWEEPS), metavar="FILE",
                   help="dyngrasp sweep result JSONs (param conveyor.speed) for the plot (default: "
                        + " and ".join(DEFAULT_SWEEPS) + ")")
    p.add_argument("--no-video", action="store_true", help="run the episodes without rendering or videos")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="env config override with a YAML value for every scene, repeatable "
                        "(e.g. --set task.time_limit=3)")
    p.add_argument("--threads", type=_positive_int, default=2, help="torch threads of the detector (default 2)")


def main(args: argparse.Namespace) -> int:
    """Run the demo of ``args`` (from :func:`add_parser`); returns the exit code. Bad scenes or overrides
    raise :class:`~dyngrasp.app.bench.BenchError`."""
    t0 = time.perf_counter()
    names = [s.strip() for s in str(args.scenes).split(",") if s.strip()]
    bad = [s for s in names if s not in SCENES]
    if bad or not names:
        raise BenchError(f"unknown scene {', '.join(bad) or '(none)'}; valid scenes: {', '.join(SCENES)}")
    overrides = parse_overrides(args.overrides)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"seed": args.seed, "episodes": args.episodes, "overrides": overrides, "scenes": {}}
    for name in names:
        video = None if args.no_video else str(out / f"{name}.mp4")
        t1 = time.perf_counter()
        recs = run_scene(SCENES[name], args.episodes, args.seed, video, overrides, args.threads)
        wall = time.perf_counter() - t1
        wins = sum(r["success"] for r in recs)
        print(f"{name}: {wins}/{len(recs)} successful in {wall:.1f} s wall" + (f"; wrote {video}" if video else ""))
        summary["scenes"][name] = {"env": SCENES[name], "episodes": recs, "wall_time_s": wall, "video": video}
    plot = plot_success_vs_speed(args.sweeps, str(out / "success_vs_speed.png"))
    if plot:
        print(f"wrote {plot}")
    summary.update(plot=plot, wall_time_s=time.perf_counter() - t0)
    write_json(str(out / "demo.json"), summary)
    print(f"wrote {out / 'demo.json'}; demo took {summary['wall_time_s']:.1f} s wall")
    return 0


demo_command = main


# ------------------------------------------------------------------------------------------------- drawing
def project_world(points: Any, K: np.ndarray, T_world_cam: np.ndarray,
                  shape: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates (N, 2) (u, v; pixel centres at +0.5, :func:`dyngrasp.pointcloud.project`) of world
    points (N, 3) m seen by a camera with intrinsics ``K`` and pose ``T_world_cam`` (camera-to-world, OpenCV
    frame), and a (N,) mask of the drawable ones: finite, more than :data:`NEAR` m in front of the camera and,
    given the image ``shape`` (H, W), not absurdly far outside it."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    pc = transform_points(invert_transform(T_world_cam), p)
    ok = np.isfinite(pc).all(axis=1) & (pc[:, 2] > NEAR)
    uv = project(np.where(ok[:, None], pc, [0.0, 0.0, 1.0]), K)
    ok &= np.isfinite(uv).all(axis=1)
    if shape is not None:
        lim = 4.0 * max(shape)
        ok &= (np.abs(uv) < lim).all(axis=1)
    return uv, ok


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: the bitmap font
        return ImageFont.load_default()


def _label(draw: Any, xy: tuple[int, int], lines: Sequence[str], size: int = 14) -> None:
    """White text lines on a black box with its top-left corner at ``xy`` (pixels)."""
    font = _font(size)
    text = "\n".join(lines)
    x0, y0, x1, y1 = draw.multiline_textbbox(xy, text, font=font)
    draw.rectangle((x0 - 4, y0 - 3, x1 + 4, y1 + 3), fill=BOX)
    draw.multiline_text(xy, text, fill=TEXT, font=font)


def _points(value: Any) -> np.ndarray:
    """(N, 3) float array of an overlay entry (None or malformed: empty)."""
    if value is None:
        return np.zeros((0, 3))
    try:
        return np.asarray(value, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        return np.zeros((0, 3))


def draw_overlay(rgb: np.ndarray, overlay: dict[str, Any] | None, K: np.ndarray, T_world_cam: np.ndarray,
                 lines: Sequence[str] = ()) -> np.ndarray:
    """A copy of the camera image ``rgb`` (H, W, 3 uint8) with the policy's ``overlay`` drawn on it: the
    ``candidates`` (N, 3 world m) as small cyan circles, the predicted ``path`` (M, 3 world m) as a yellow
    polyline, the ``target`` (3, world m) as a red ring with a cross, and the text ``lines`` top left.
    ``K``/``T_world_cam``: the image's intrinsics and camera-to-world pose (OpenCV frame). Points behind the
    camera are not drawn; a missing or malformed entry draws nothing."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8))
    draw = ImageDraw.Draw(img)
    shape = rgb.shape[:2]
    ov = overlay or {}
    # PIL's integer coordinate i addresses pixel i, which holds the continuous coordinates [i, i + 1)
    uv, ok = project_world(_points(ov.get("path")), K, T_world_cam, shape)
    run: list[tuple[float, float]] = []  # consecutive drawable points; a point behind the camera splits it
    for (u, v), good in zip(np.floor(uv), ok, strict=True):
        if good:
            run.append((float(u), float(v)))
        elif run:
            _polyline(draw, run)
            run = []
    if run:
        _polyline(draw, run)
    uv, ok = project_world(_points(ov.get("candidates")), K, T_world_cam, shape)
    for u, v in np.floor(uv[ok]):
        draw.ellipse((u - 3, v - 3, u + 3, v + 3), outline=CANDIDATE, width=2)
    target = _points(ov.get("target"))[:1]
    uv, ok = project_world(target, K, T_world_cam, shape)
    for u, v in np.floor(uv[ok]):
        draw.ellipse((u - 9, v - 9, u + 9, v + 9), outline=TARGET, width=3)
        draw.line((u - 13, v, u + 13, v), fill=TARGET, width=2)
        draw.line((u, v - 13, u, v + 13), fill=TARGET, width=2)
    if lines:
        _label(draw, (8, 6), lines)
    return np.asarray(img)


def _polyline(draw: Any, pts: list[tuple[float, float]]) -> None:
    if len(pts) == 1:
        u, v = pts[0]
        draw.ellipse((u - 2, v - 2, u + 2, v + 2), fill=PATH)
    else:
        draw.line(pts, fill=PATH, width=2, joint="curve")


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left`` (H, W1, 3) and ``right`` (H2, W2, 3) uint8 side by side, ``right`` resized (aspect kept) to
    height H: (H, W1 + round(W2 * H / H2), 3)."""
    from PIL import Image

    h = left.shape[0]
    if right.shape[0] != h:
        w = max(1, int(round(right.shape[1] * h / right.shape[0])))
        right = np.asarray(Image.fromarray(np.ascontiguousarray(right)).resize((w, h), Image.BILINEAR))
    return np.concatenate([np.asarray(left, dtype=np.uint8), np.asarray(right, dtype=np.uint8)[..., :3]], axis=1)


def _pad(frame: np.ndarray, block: int = 8) -> np.ndarray:
    """Black-pad ``frame`` on the right and bottom to multiples of ``block`` pixels (what the encoder wants)."""
    h, w = frame.shape[:2]
    ph, pw = -h % block, -w % block
    return np.pad(frame, ((0, ph), (0, pw), (0, 0))) if ph or pw else frame


def _tag(rgb: np.ndarray, text: str) -> np.ndarray:
    """A copy of ``rgb`` with a small caption ``text`` bottom left."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8))
    _label(ImageDraw.Draw(img), (8, rgb.shape[0] - 22), [text], size=12)
    return np.asarray(img)


class _Writer:
    """An MP4 (H.264) writer with the settings of :class:`dyngrasp.app.jobs._Video`."""

    def __init__(self, path: str, fps: float) -> None:
        import imageio.v2 as imageio

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.writer = imageio.get_writer(path, fps=fps, macro_block_size=8, quality=7)
        self.frames = 0

    def add(self, frame: np.ndarray, repeat: int = 1) -> None:
        frame = _pad(frame)
        for _ in range(repeat):
            self.writer.append_data(frame)
            self.frames += 1

    def close(self) -> None:
        self.writer.close()


# ------------------------------------------------------------------------------------------------- episodes
def _overlay(policy: Any) -> dict[str, Any]:
    """The policy's ``overlay()`` dict; {} when it has none or it fails (the demo still runs)."""
    fn = getattr(policy, "overlay", None)
    if not callable(fn):
        return {}
    try:
        ov = fn()
    except Exception:  # noqa: BLE001 - a broken overlay must not stop the demo
        return {}
    return ov if isinstance(ov, dict) else {}


def _outcome(rec: dict[str, Any] | None) -> str:
    if rec is None:
        return "running"
    return "SUCCESS" if rec["success"] else f"FAILED ({rec['failure'] or 'unknown'})"


def run_scene(env_id: str, episodes: int, seed: int = 0, video: str | None = None,
              overrides: dict[str, Any] | None = None, threads: int = 2,
              log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Run ``episodes`` closed-loop episodes (default options) of ``env_id`` with seeds ``seed``..; with
    ``video``, write them all to that MP4 (camera view with the overlay beside the third-person view, each
    episode's last frame held :data:`HOLD_S` s with its outcome). Logs one line per episode; returns the
    episodes' records (:func:`dyngrasp.app.jobs.episode_record`: seed, success, failure, time s, steps,
    return) with ``wall_time_s`` added."""
    import policies

    from ..registry import OptionError
    from .jobs import JobError, episode_record, make_env, pin_threads

    pin_threads(threads)
    try:
        env = make_env(env_id, overrides, render_mode="rgb_array" if video else None)
    except JobError as e:
        raise BenchError(str(e)) from None
    writer = None
    try:
        try:
            policy = policies.make_policy("closed_loop", env, seed=seed)
        except OptionError as e:
            raise BenchError(str(e)) from None
        pin_threads(threads)  # a detector may have set its own count
        u = env.unwrapped
        cfg = u.cfg
        fps = float(u.metadata.get("render_fps", cfg.sim.control_hz))
        max_steps = 10 * int(math.ceil(cfg.task.time_limit * cfg.sim.control_hz)) + 100
        writer = _Writer(video, fps) if video else None
        records = []
        for i in range(episodes):
            s = seed + i
            t0 = time.perf_counter()
            if hasattr(policy, "seed"):
                policy.seed(s)
            obs, info = env.reset(seed=s)
            policy.reset(obs, info)
            head = f"{env_id}  episode {i + 1}/{episodes}  seed {s}"
            frame = _compose(u, env, policy, obs, info, head, None) if writer else None
            if frame is not None:
                writer.add(frame)
            steps, ret = 0, 0.0
            while True:
                obs, reward, terminated, truncated, info = env.step(policy.act(obs, info))
                steps += 1
                ret += float(reward)
                done = terminated or truncated
                rec = episode_record(s, info, steps, ret) if done else None
                if writer:
                    frame = _compose(u, env, policy, obs, info, head, rec)
                    writer.add(frame, repeat=max(1, int(round(HOLD_S * fps))) if done else 1)
                if done:
                    break
                if steps >= max_steps:
                    raise RuntimeError(f"{env_id} episode (seed {s}) did not end in {max_steps} steps")
            rec = {**episode_record(s, info, steps, ret), "wall_time_s": time.perf_counter() - t0}
            records.append(rec)
            ok = "success" if rec["success"] else "failed"
            log(f"{env_id}  seed {s}: {ok:<7} failure={rec['failure'] or '-':<12} "
                f"sim {rec['time']:.2f} s  ({steps} steps, {rec['wall_time_s']:.1f} s wall)")
        return records
    finally:
        if writer is not None:
            writer.close()
        env.close()


def _compose(u: Any, env: Any, policy: Any, obs: dict, info: dict, head: str,
             rec: dict[str, Any] | None) -> np.ndarray:
    """One video frame: the camera view with the overlay and labels beside the third-person view."""
    frame = u.frame(obs)
    ov = _overlay(policy)
    phase = ov.get("phase", getattr(policy, "phase", "?"))
    t = float(info.get("time", 0.0))
    lines = [head, f"phase {phase}   t = {t:5.2f} s (sim)", f"outcome: {_outcome(rec)}"]
    cam = draw_overlay(np.asarray(obs["rgb"]), ov, frame.K, frame.T_world_cam, lines)
    cam = _tag(cam, "robot camera: o grasps  (+) target  -- predicted path (1 s)")
    third = _tag(np.asarray(env.render()), "third-person view")
    return side_by_side(cam, third)


# ------------------------------------------------------------------------------------------------- the plot
def load_sweep(path: str) -> dict[str, Any] | None:
    """The ``dyngrasp sweep --out`` result at ``path`` (``env``, ``policy``, ``policy_options``, ``param``,
    ``rows``: each with ``value``, ``success_rate``, ``ci95``, ``episodes``), or None with a one-line note
    when it is missing, unreadable or not a sweep of :data:`SPEED_PARAM`."""
    p = Path(path)
    if not p.is_file():
        print(f"note: sweep file {path} not found")
        return None
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        print(f"note: sweep file {path} is not readable JSON ({e})")
        return None
    rows = d.get("rows") if isinstance(d, dict) else None
    if not rows or not isinstance(rows, list):
        print(f"note: sweep file {path} has no rows")
        return None
    param = d.get("param", rows[0].get("param"))
    if param != SPEED_PARAM:
        print(f"note: sweep file {path} sweeps {param!r}, not {SPEED_PARAM}")
        return None
    return d


def sweep_label(sweep: dict[str, Any]) -> str:
    """The curve's name: ``oracle tier (expert)`` for privileged runs (a ``privileged`` field, or the expert /
    an oracle detector), ``RGB-D <detector>`` for the closed loop."""
    row = sweep["rows"][0]
    policy = sweep.get("policy") or row.get("policy") or "?"
    opts = {**((row.get("policy_config") or {}).get("options") or {}), **(sweep.get("policy_options") or {})}
    detector = opts.get("detector")
    if isinstance(detector, dict):
        detector = detector.get("name")
    privileged = sweep.get("privileged", row.get("privileged"))
    if privileged is None:
        privileged = policy == "expert" or detector == "oracle"
    if privileged:
        return f"oracle tier ({policy})"
    if policy == "closed_loop":
        return f"RGB-D {detector or 'rngnet'}"
    return f"{policy}" + (f" ({detector})" if detector else "")


def _rate_ci(row: dict[str, Any]) -> tuple[float, float, float]:
    """(rate, lo, hi) of a row in [0, 1]: its ``ci95``, else Wilson from ``successes`` / ``episodes``."""
    from ..evaluation.stats import wilson_interval

    n = int(row.get("episodes", 0))
    rate = row.get("success_rate")
    k = int(row.get("successes", round((rate or 0.0) * n)))
    rate = float(rate) if rate is not None else (k / n if n else 0.0)
    ci = row.get("ci95") or wilson_interval(k, n)
    return rate, float(ci[0]), float(ci[1])


def plot_success_vs_speed(paths: Sequence[str], out: str) -> str | None:
    """Plot success rate (%) with 95 % Wilson intervals (error bars and a band) against belt speed (cm/s)
    for each ``dyngrasp sweep`` result in ``paths`` (one curve each, :func:`sweep_label`) to the PNG ``out``;
    returns its path, or None (after a one-line note per bad file) when any file is missing or unusable."""
    sweeps = [load_sweep(p) for p in paths]
    if not paths or any(s is None for s in sweeps):
        print("note: skipping the success-vs-speed plot")
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    try:
        episodes: set[int] = set()
        envs: set[str] = set()
        for s in sweeps:
            assert s is not None
            rows = sorted(s["rows"], key=lambda r: float(r["value"]))
            x = np.array([100.0 * float(r["value"]) for r in rows])
            y, lo, hi = (100.0 * np.array(c) for c in zip(*(_rate_ci(r) for r in rows), strict=True))
            episodes.update(int(r.get("episodes", 0)) for r in rows)
            envs.add(str(s.get("env", rows[0].get("env", "?"))))
            line = ax.errorbar(x, y, yerr=[y - lo, hi - y], fmt="o-", capsize=4, lw=1.5, label=sweep_label(s))
            ax.fill_between(x, lo, hi, color=line[0].get_color(), alpha=0.15, lw=0)
        ax.set_xlabel("belt speed (cm/s)")
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=9)
        n = "/".join(str(e) for e in sorted(episodes))
        ax.set_title(f"{', '.join(sorted(envs))} · {n} episodes per speed · 95 % Wilson intervals", fontsize=9)
        fig.tight_layout()
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out)
    finally:
        plt.close(fig)
    return str(out)
