"""``dyngrasp train-selector``: MaskablePPO (sb3-contrib) on ``GraspSelect-v0``, with behaviour-cloned starts.

    dyngrasp train-selector --scene conveyor --detector noisy_oracle --timesteps 20000 --n-envs 2 --out out/sel \\
        --init bc --set conveyor.speed=0.2

What it writes under ``--out``: ``logs/`` (SB3's CSV ``progress.csv`` and TensorBoard events; a resumed run
in ``logs/resume_<steps>/``), ``checkpoints/``
(every ``--checkpoint-every`` steps; ``--resume`` continues from the newest), ``evaluations.json`` (the success
rate on held-out seeds every ``--eval-every`` steps, beside the best-score selector's on the same seeds),
``learning_curve.png``, ``selector.zip`` (the final policy) and ``selector.json`` (its card: the command, steps,
wall time, evaluation). ``--init bc`` first clones the best-score selector: its decisions (``info
["heuristic_action"]``) for ``--bc-decisions`` steps, the policy trained on them by cross-entropy over the
masked actions and the value head on their discounted returns, saved as ``bc_init.zip``; ``--init PATH`` starts
from any earlier selector zip. Seeds: training episodes draw from 1 000 000 up, evaluation uses 900 000 up,
never the benchmarks' 0-49 nor the tuning seeds 100-149. Each env process runs torch with one thread.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .bench import BenchError, parse_overrides

TRAIN_SEED = 1_000_000
EVAL_SEED = 900_000


def add_parser(sub: Any, _positive_int: Any) -> None:
    """Register ``train-selector`` on the main parser's sub-parsers."""
    p = sub.add_parser("train-selector", help="train a MaskablePPO grasp selector on GraspSelect-v0")
    p.add_argument("--scene", default="conveyor", help="conveyor | handover | clutter (default conveyor)")
    p.add_argument("--detector", default="noisy_oracle", help="the closed loop's perception tier (default "
                                                               "noisy_oracle)")
    p.add_argument("--timesteps", type=_positive_int, default=20_000, help="PPO steps (decisions) in all")
    p.add_argument("--n-envs", type=_positive_int, default=2, help="SubprocVecEnv processes (default 2)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument("--init", default=None, help="bc (clone the best-score selector first) or a selector zip")
    p.add_argument("--bc-decisions", type=_positive_int, default=2000, help="decisions cloned for --init bc")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene config override, repeatable: --set conveyor.speed=0.2")
    p.add_argument("--eval-every", type=_positive_int, default=2000, help="steps between evaluations")
    p.add_argument("--eval-episodes", type=_positive_int, default=20, help="held-out episodes per evaluation")
    p.add_argument("--checkpoint-every", type=_positive_int, default=2000, help="steps between checkpoints")
    p.add_argument("--n-steps", type=_positive_int, default=128, help="PPO rollout steps per env per update")
    p.add_argument("--seed", type=int, default=0, help="seed of the learner")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {"scene": args.scene, "detector": args.detector, "overrides": parse_overrides(args.overrides)}


def make_selection_env(kwargs: dict[str, Any], seed: int) -> Any:
    """A factory of ``GraspSelect-v0`` (with a Monitor) whose episodes draw seeds from ``seed``; one torch thread."""
    def make() -> Any:
        import gymnasium as gym
        import torch
        from stable_baselines3.common.monitor import Monitor

        import envs  # noqa: F401
        import policies  # noqa: F401 - registers GraspSelect-v0

        torch.set_num_threads(1)
        env = Monitor(gym.make("GraspSelect-v0", **kwargs))
        env.reset(seed=seed)
        return env
    return make


def evaluate(model: Any, kwargs: dict[str, Any], episodes: int, seed: int = EVAL_SEED,
             heuristic: bool = False) -> dict[str, Any]:
    """Success rate over ``episodes`` held-out episodes (seeds ``seed + i``; in clutter per grasp attempt) of
    ``model`` (deterministic, masked) or, with ``heuristic``, of the best-score selector's own decisions."""
    env = make_selection_env(kwargs, seed)()
    wins, attempts, returns, decisions = 0, 0, [], 0
    try:
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            done, ret = False, 0.0
            while not done:
                mask = env.unwrapped.action_masks()
                if heuristic:
                    a = info["heuristic_action"]
                else:
                    a, _ = model.predict(obs, action_masks=mask, deterministic=True)
                obs, r, term, trunc, info = env.step(int(a))
                ret += float(r)
                decisions += 1
                done = term or trunc
            if "attempts" in info:  # clutter: the rate is per grasp attempt
                wins += int(info.get("successes", 0))
                attempts += int(info["attempts"])
            else:
                wins += int(bool(info.get("success", False)))
                attempts += 1
            returns.append(ret)
    finally:
        env.close()
    return {"episodes": episodes, "successes": wins, "trials": attempts,
            "success_rate": wins / attempts if attempts else 0.0, "mean_return": float(np.mean(returns)),
            "decisions": decisions}


def _ppo(env: Any, args: argparse.Namespace) -> Any:
    from sb3_contrib import MaskablePPO

    return MaskablePPO("MlpPolicy", env, n_steps=args.n_steps, batch_size=64, n_epochs=10, learning_rate=3e-4,
                       gamma=0.99, gae_lambda=0.95, ent_coef=0.01, seed=args.seed, device="cpu",
                       policy_kwargs={"net_arch": [64, 64]}, tensorboard_log=None, verbose=0)


def behaviour_clone(model: Any, kwargs: dict[str, Any], decisions: int, seed: int, progress: bool,
                    gamma: float = 0.99, epochs: int = 30) -> dict[str, Any]:
    """Clone the best-score selector into ``model``'s policy: ``decisions`` of its decisions (episodes from
    ``seed``), cross-entropy on the masked logits and the value head on the discounted returns. Returns the
    data's size and the final training accuracy."""
    import torch
    from tqdm import tqdm

    env = make_selection_env(kwargs, seed)()
    X, M, A, G = [], [], [], []
    bar = tqdm(total=decisions, desc="bc: decisions", disable=not progress, file=sys.stderr)
    ep = 0
    try:
        while len(X) < decisions:
            obs, info = env.reset(seed=seed + ep)
            ep += 1
            rewards, done = [], False
            while not done:
                X.append(obs)
                M.append(env.unwrapped.action_masks())
                A.append(info["heuristic_action"])
                obs, r, term, trunc, info = env.step(int(A[-1]))
                rewards.append(float(r))
                done = term or trunc
                bar.update(1)
            g, ret = [], 0.0
            for r in reversed(rewards):
                ret = r + gamma * ret
                g.append(ret)
            G.extend(reversed(g))
    finally:
        env.close()
        bar.close()
    x = torch.as_tensor(np.asarray(X), dtype=torch.float32)
    m = torch.as_tensor(np.asarray(M), dtype=torch.bool)
    a = torch.as_tensor(np.asarray(A), dtype=torch.long)
    g = torch.as_tensor(np.asarray(G), dtype=torch.float32)
    pol = model.policy
    opt = torch.optim.Adam(pol.parameters(), lr=1e-3)
    rng = np.random.default_rng(seed)
    acc = 0.0
    for _ in range(epochs):
        for idx in np.array_split(rng.permutation(len(x)), max(1, len(x) // 64)):
            i = torch.as_tensor(idx)
            feats = pol.extract_features(x[i], pol.pi_features_extractor)
            lat_pi, lat_vf = pol.mlp_extractor(feats)
            logits = pol.action_net(lat_pi).masked_fill(~m[i], -1e8)
            loss = torch.nn.functional.cross_entropy(logits, a[i])
            loss = loss + 0.5 * torch.nn.functional.mse_loss(pol.value_net(lat_vf).squeeze(-1), g[i])
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        feats = pol.extract_features(x, pol.pi_features_extractor)
        lat_pi, _ = pol.mlp_extractor(feats)
        pred = pol.action_net(lat_pi).masked_fill(~m, -1e8).argmax(-1)
        acc = float((pred == a).float().mean())
    return {"decisions": len(x), "episodes": ep, "train_accuracy": acc,
            "keep_fraction": float((a == m.shape[1] - 1).float().mean())}


def _latest_checkpoint(folder: Path) -> Path | None:
    zips = sorted(folder.glob("selector_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    return zips[-1] if zips else None


def plot_curve(evals: list[dict[str, Any]], heuristic: dict[str, Any] | None, path: Path, title: str) -> None:
    """Held-out success rate against PPO steps, with the best-score selector's as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    if evals:
        ax.plot([e["timesteps"] for e in evals], [e["success_rate"] for e in evals], "o-", label="MaskablePPO")
    if heuristic is not None:
        ax.axhline(heuristic["success_rate"], color="k", ls="--", label="best-score selector")
    ax.set_xlabel("PPO steps (decisions)")
    ax.set_ylabel("held-out success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    """Train (see the module docstring); returns the exit code. Bad input raises :class:`BenchError`."""
    try:
        from sb3_contrib import MaskablePPO
        from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
        from stable_baselines3.common.logger import configure
        from stable_baselines3.common.vec_env import SubprocVecEnv
    except ImportError:
        raise BenchError("train-selector needs sb3-contrib: pip install -e '.[sb3]'") from None
    from policies.selection_env import SCENES

    if args.scene not in SCENES:
        raise BenchError(f"unknown scene {args.scene!r}; valid scenes: {', '.join(SCENES)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kwargs = _env_kwargs(args)
    make_selection_env(kwargs, EVAL_SEED)().close()  # bad scene options fail here, before the processes start
    t0 = time.perf_counter()
    evals_path = out / "evaluations.json"
    state = json.loads(evals_path.read_text()) if args.resume and evals_path.is_file() else {}
    evals: list[dict[str, Any]] = state.get("evaluations", [])
    venv = SubprocVecEnv([make_selection_env(kwargs, TRAIN_SEED + 10_000 * i) for i in range(args.n_envs)])
    try:
        ckpt = _latest_checkpoint(out / "checkpoints") if args.resume else None
        bc = state.get("bc")
        if ckpt is not None:
            model = MaskablePPO.load(str(ckpt), env=venv, device="cpu")
            print(f"resumed from {ckpt} at {model.num_timesteps} steps")
        elif args.init and args.init != "bc":
            if not Path(args.init).is_file():
                raise BenchError(f"--init {args.init!r}: no such selector zip")
            model = MaskablePPO.load(args.init, env=venv, device="cpu")
            model.num_timesteps = 0
        else:
            model = _ppo(venv, args)
            if args.init == "bc":
                bc = behaviour_clone(model, kwargs, args.bc_decisions, TRAIN_SEED + 500_000, not args.no_progress)
                model.save(out / "bc_init.zip")
                print(f"bc      {bc['decisions']} decisions of the best-score selector ({bc['episodes']} episodes), "
                      f"train accuracy {bc['train_accuracy']:.3f}; wrote {out / 'bc_init.zip'}")
        # a resumed run logs to its own folder: SB3's CSV writer starts its file anew
        logs = out / "logs" if ckpt is None else out / "logs" / f"resume_{model.num_timesteps}"
        model.set_logger(configure(str(logs), ["csv", "tensorboard"]))
        heuristic = state.get("heuristic") or evaluate(None, kwargs, args.eval_episodes, heuristic=True)

        def record() -> None:
            e = evaluate(model, kwargs, args.eval_episodes)
            e["timesteps"] = int(model.num_timesteps)
            e["wall_s"] = time.perf_counter() - t0 + state.get("wall_s", 0.0)
            evals.append(e)
            evals_path.write_text(json.dumps({"heuristic": heuristic, "bc": bc, "evaluations": evals,
                                              "wall_s": e["wall_s"]}, indent=2))
            print(f"eval    {e['timesteps']:7d} steps: {e['successes']}/{e['trials']} held-out successes "
                  f"(best-score selector {heuristic['successes']}/{heuristic['episodes']})", flush=True)

        class Evaluate(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.next = (model.num_timesteps // args.eval_every + 1) * args.eval_every

            def _on_step(self) -> bool:
                if self.num_timesteps >= self.next:
                    self.next += args.eval_every
                    record()
                return True

        if not evals:
            record()  # the start: the clone's (or a fresh policy's) rate
        left = args.timesteps - int(model.num_timesteps)
        if left > 0:
            ck = CheckpointCallback(max(1, args.checkpoint_every // args.n_envs), str(out / "checkpoints"),
                                    name_prefix="selector")
            model.learn(left, callback=[ck, Evaluate()], reset_num_timesteps=False,
                        progress_bar=not args.no_progress)
        if not evals or evals[-1]["timesteps"] != model.num_timesteps:
            record()
        model.save(out / "selector.zip")
        wall = time.perf_counter() - t0 + state.get("wall_s", 0.0)
        title = f"GraspSelect-v0 {args.scene}, {args.detector}, {kwargs['overrides'] or 'defaults'}"
        plot_curve(evals, heuristic, out / "learning_curve.png", title)
        card = {"command": "dyngrasp " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else None,
                "scene": args.scene, "detector": args.detector, "overrides": kwargs["overrides"],
                "timesteps": int(model.num_timesteps), "n_envs": args.n_envs, "wall_s": round(wall, 1),
                "init": args.init, "bc": bc, "evaluation": evals[-1], "heuristic_evaluation": heuristic,
                "eval_seeds": [EVAL_SEED, EVAL_SEED + args.eval_episodes - 1], "k": int(model.action_space.n) - 1,
                "date": time.strftime("%Y-%m-%d")}
        (out / "selector.json").write_text(json.dumps(card, indent=2))
        print(f"wrote {out / 'selector.zip'}, {out / 'selector.json'}, {out / 'learning_curve.png'} "
              f"({wall / 60:.1f} min, {model.num_timesteps} steps)")
    finally:
        venv.close()
    return 0
