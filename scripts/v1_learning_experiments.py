"""Three ways tried to make PPO beat the PD follower on CropRowNav-v1: residual learning, proximity shaping, imitation.

* ``--residual SCALE`` (residual policy learning: Silver et al. 2018, "Residual Policy
  Learning"; Johannink et al. 2019): the executed action is
  ``clip(pd(obs) + SCALE * a, -1, 1)`` with ``a`` PPO's action. PPO's action head starts
  near zero and its exploration noise small (``--log-std-init``), so training starts at
  the PD follower's performance and learns a correction of it.
* ``--proximity W`` (reward shaping): each step also pays ``-W * (1 - c / MARGIN)`` when
  the smallest clearance ``c`` between a wheel's contact disc and a plant's bounding
  disc is below ``--margin`` (m), so a near miss costs before a contact ends the
  episode. The shaping is a training wrapper; the evaluation uses the task's reward.
* ``--imitate STEPS`` (a warm start by behaviour cloning, then fine-tuning by RL): the
  PD follower drives the training environments for STEPS steps; PPO's action mean is
  regressed on its actions in the episodes it ends safely, and PPO's value function on
  the discounted (normalised) returns of all finished episodes; then PPO trains from there.
  Unlike ``--residual`` the network itself is the policy, so it can leave the PD
  follower's behaviour wherever that pays.

PPO trains with VecNormalize on training seeds (< 10000), with ``--recipe paper``: the
paper's hyperparameters (a constant learning rate; the first experiments) or ``--recipe v1``:
the shipped CropRowNav-v1 ones (the learning rate decayed linearly to 0 over the run, an
entropy bonus and 64 robots; the experiments of docs/results.md ran with ``--robots 8``).
Every ``--eval-every`` steps the deterministic policy is evaluated on the held-out
episodes 10000-10419; the figures go to ``OUT/experiment.json``, with the model and the
VecNormalize statistics beside it, and the last evaluation's episodes to
``OUT/episodes.csv`` and ``OUT/summary.json`` as ``fourws eval --out`` writes them, so
that scripts/results_table_v1.py can pair them with the PD follower's (docs/results.md,
section 6).

    python scripts/v1_learning_experiments.py --residual 0.5 --seed 0 --out runs/v1-residual-seed0
    python scripts/v1_learning_experiments.py --proximity 1 --seed 0 --out runs/v1-proximity-seed0
    python scripts/v1_learning_experiments.py --recipe v1 --robots 8 --residual 0.5 --timesteps 1000000 \
        --seed 0 --out runs/v1-residual-ent-seed0
    python scripts/v1_learning_experiments.py --recipe v1 --robots 8 --imitate 200000 --timesteps 1000000 \
        --seed 0 --out runs/v1-imitate-ent-seed0
    python scripts/v1_learning_experiments.py --table runs/v1-residual-seed* runs/v1-proximity-seed*   # the table
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor, VecNormalize

from fourws.envs.spec import get_spec
from fourws.rl.controllers import WaypointPD
from fourws.rl.evaluation import evaluate, wilson_interval
from fourws.rl.hyperparams import resolve
from fourws.rl.sb3 import BatchedVecEnv
from fourws.sim.robot import wheel_contact_points

ENV = "fourws/CropRowNav-v1"
# Whose section of fourws/rl/hyperparams/ppo.yml each --recipe trains with.
RECIPES = {"paper": "fourws/CropRowNav-v0", "v1": ENV}


class ResidualOnPD(VecEnvWrapper):
    """Adds the PD follower's action to the agent's (scaled) one; the PD sees the raw observation."""

    def __init__(self, venv, scale: float) -> None:
        super().__init__(venv)
        self.pd = WaypointPD(get_spec(ENV).make_config())
        self.scale = scale
        self._obs: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        self._obs = self.venv.reset()
        self.pd.reset()
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        base = self.pd(self._obs)
        self.venv.step_async(np.clip(base + self.scale * np.asarray(actions).reshape(base.shape), -1.0, 1.0))

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        self._obs = obs
        return obs, reward, done, infos


class EvaluateAt(BaseCallback):
    """Calls ``evaluate`` before the first rollout that starts at or after each of ``steps`` (timesteps)."""

    def __init__(self, steps: list[int], evaluate) -> None:
        super().__init__()
        self.steps, self.evaluate = list(steps), evaluate

    def _on_rollout_start(self) -> None:
        if self.steps and self.num_timesteps >= self.steps[0]:
            self.steps.pop(0)
            self.evaluate()

    def _on_step(self) -> bool:
        return True


def clearance(task, i: int) -> float:
    """Smallest distance (m) between robot ``i``'s wheel contact discs and its field's plant bounding discs."""
    field, g = task.episodes[i].field, task.world.robot.geometry
    wheels = wheel_contact_points(task.world.pose[i:i + 1], g)[0]
    d = np.hypot(*(wheels[:, None, :] - field.plant_xy[None]).transpose(2, 0, 1))
    return float((d - field.plant_radius[None] - g.wheel_width / 2).min())


class ProximityPenalty(VecEnvWrapper):
    """Subtracts ``weight * (1 - c / margin)`` from the reward while the clearance ``c`` < ``margin``.

    Judged on the state after the step. A robot whose episode has just ended is skipped:
    the task has already placed it at its next episode's start.
    """

    def __init__(self, venv, weight: float, margin: float) -> None:
        super().__init__(venv)
        self.weight, self.margin = weight, margin
        self.task = venv.unwrapped.venv.task

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        for i in np.flatnonzero(~done):
            c = clearance(self.task, i)
            if c < self.margin:
                reward[i] -= self.weight * (1.0 - max(c, 0.0) / self.margin)
        return obs, reward, done, infos


def episode_targets(rewards: np.ndarray, dones: np.ndarray, wins: np.ndarray,
                    gamma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per step of (T, N) step records of N robots: the discounted return to the end of the step's
    episode, whether that episode ended in success, and whether it ended within the records.

    ``dones[t, i]`` marks the last step of an episode and ``wins[t, i]`` its outcome
    (read only there).
    """
    ret, win, finished = np.zeros(rewards.shape), np.zeros(rewards.shape, bool), np.zeros(rewards.shape, bool)
    g, w, f = np.zeros(rewards.shape[1]), np.zeros(rewards.shape[1], bool), np.zeros(rewards.shape[1], bool)
    for t in reversed(range(len(rewards))):  # backwards, so each step sees its episode's end
        g = rewards[t] + gamma * g * ~dones[t]
        w = np.where(dones[t], wins[t], w)
        f = f | dones[t]
        ret[t], win[t], finished[t] = g, w, f
    return ret, win, finished


def imitate_pd(model: PPO, venv: VecNormalize, steps: int, epochs: int, seed: int) -> dict:
    """Warm-start ``model`` by behaviour cloning of the PD follower (see the module docstring).

    The PD follower sees the raw observations; the regression uses them normalised with
    the VecNormalize statistics of the end of the demonstrations (which it updates), and
    rewards normalised likewise. Episodes still running at the end are left out. The
    demonstrations are the first episodes of the run's ``monitor.csv``.

    Returns:
        what was used: demonstration steps, finished and safely ended episodes, and the
        final action (MSE, action units squared) and value losses.
    """
    pd = WaypointPD(get_spec(ENV).make_config())
    n = venv.num_envs
    venv.reset()
    raw = venv.get_original_obs()
    obs, acts, rews, dones, wins = [], [], [], [], []
    for _ in range(-(-steps // n)):
        a = pd(raw)
        obs.append(raw)
        acts.append(a)
        _, _, done, infos = venv.step(a)
        raw = venv.get_original_obs()
        rews.append(venv.get_original_reward())
        dones.append(done)
        wins.append([bool(info["is_success"]) for info in infos])
    done_all, win_all = np.asarray(dones), np.asarray(wins)
    ret, win, finished = episode_targets(venv.normalize_reward(np.asarray(rews)), done_all, win_all, model.gamma)
    x = torch.as_tensor(venv.normalize_obs(np.concatenate(obs)), dtype=torch.float32)
    y = torch.as_tensor(np.clip(np.concatenate(acts), -1.0, 1.0), dtype=torch.float32)
    returns = torch.as_tensor(ret.reshape(-1), dtype=torch.float32)
    keep_v = torch.as_tensor(finished.reshape(-1))
    keep_pi = torch.as_tensor((finished & win).reshape(-1))  # v1: a contact ends an episode, so a success is safe
    policy = model.policy
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(x), generator=generator).split(256):
            mean = policy.get_distribution(x[idx]).distribution.mean
            value = policy.predict_values(x[idx]).flatten()
            pi_w, v_w = keep_pi[idx].float(), keep_v[idx].float()
            pi_loss = (((mean - y[idx]) ** 2).sum(-1) * pi_w).sum() / pi_w.sum().clamp(min=1.0)
            v_loss = (((value - returns[idx]) ** 2) * v_w).sum() / v_w.sum().clamp(min=1.0)
            optimizer.zero_grad()
            (pi_loss + 0.5 * v_loss).backward()
            optimizer.step()
    return {"steps": len(obs) * n, "epochs": epochs, "episodes": int(done_all.sum()),
            "safe_episodes": int((done_all & win_all).sum()),
            "action_mse": pi_loss.item(), "value_mse": v_loss.item()}


def table(run_dirs: list[str]) -> str:
    """A markdown table of finished experiments: safe success on the test episodes at every evaluation
    (every experiment is PPO with VecNormalize; the paper's hyperparameters unless the row says otherwise)."""
    runs = [json.loads((Path(d) / "experiment.json").read_text()) for d in run_dirs]
    steps = sorted({c["timesteps"] for r in runs for c in r["curve"]})
    # Evaluations fall a little past each multiple of --eval-every (whole rollouts): label them by it.
    lines = ["| experiment | seed | " + " | ".join(f"{(t if t < 100_000 else round(t, -4)) / 1000:.0f}k" for t in steps)
             + " | last, 95 % CI |", "|---|---|" + "---|" * len(steps) + "---|"]
    for r in runs:
        name = (f"residual on PD, scale {r['residual']:g}" if r["residual"] else
                f"PPO from imitation of PD ({r['imitation']['steps'] / 1000:.0f}k steps)" if r.get("imitation") else
                "PPO alone") + (
            f", near-miss penalty {r['proximity']:g} within {r['margin']:g} m" if r["proximity"] else "") + (
            # Runs from before --robots were all made with 8.
            f", shipped v1 hyperparameters, {r.get('n_envs', 8)} robots" if r.get("recipe", "paper") == "v1" else
            f", {r['n_envs']} robots" if r.get("n_envs", 8) != 8 else "")
        at = {c["timesteps"]: c["safe_success_rate"] for c in r["curve"]}
        last = r["curve"][-1]["safe_success_rate"]
        lo, hi = wilson_interval(round(last * r["episodes"]), r["episodes"])
        lines.append(f"| {name} | {r['seed']} | " + " | ".join(f"{100 * at[t]:.1f} %" if t in at else "" for t in steps)
                     + f" | {100 * last:.1f} % ({100 * lo:.1f}–{100 * hi:.1f}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:1] == ["--table"]:
        if len(argv) < 2:
            raise SystemExit("usage: v1_learning_experiments.py --table RUN_DIR...")
        print(table(argv[1:]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--residual", type=float, default=0.0,
                        help="learn a correction of the PD follower, in action units per unit of PPO's action "
                             "(default 0: PPO alone)")
    parser.add_argument("--proximity", type=float, default=0.0, help="near-miss penalty weight (default 0: none)")
    parser.add_argument("--margin", type=float, default=0.1, help="clearance below which it applies, m")
    parser.add_argument("--imitate", type=int, default=0,
                        help="warm-start PPO by behaviour cloning of this many PD follower steps (default 0: none)")
    parser.add_argument("--imitate-epochs", type=int, default=10, help="passes over the demonstrations")
    parser.add_argument("--log-std-init", type=float, default=None,
                        help="initial log std of PPO's action noise (default -1 with --residual or --imitate, "
                             "else SB3's 0)")
    parser.add_argument("--recipe", choices=tuple(RECIPES), default="paper",
                        help="paper: the paper's PPO hyperparameters, as the first experiments were run (default); "
                             "v1: the shipped CropRowNav-v1 ones")
    parser.add_argument("--robots", type=int, default=None,
                        help="robots stepped together, n_steps each per update, as `fourws train --set n_envs=N` "
                             "(default: the recipe's, 8 for paper, 64 for v1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=600_000)
    parser.add_argument("--eval-every", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=420, help="held-out evaluation episodes from seed 10000")
    parser.add_argument("--out", required=True, help="new directory for the model and experiment.json")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if out.exists():
        parser.error(f"--out {out} exists: choose a new directory (nothing is overwritten)")
    if not (args.residual >= 0 and args.proximity >= 0 and args.margin > 0 and args.imitate >= 0
            and args.imitate_epochs >= 1):
        parser.error("--residual, --proximity and --imitate must be >= 0, --margin > 0 and --imitate-epochs >= 1")
    if args.residual and args.imitate:
        parser.error("--imitate warm-starts PPO as the whole policy: it does not combine with --residual")
    if not (args.timesteps >= args.eval_every >= 1 and args.episodes >= 1):
        parser.error("need --timesteps >= --eval-every >= 1 and --episodes >= 1")
    if args.robots is not None and args.robots < 1:
        parser.error(f"--robots must be >= 1, got {args.robots}")
    log_std = args.log_std_init if args.log_std_init is not None else (-1.0 if args.residual or args.imitate else 0.0)
    out.mkdir(parents=True)
    torch.set_num_threads(1)

    hp = resolve("ppo", RECIPES[args.recipe], overrides=None if args.robots is None else {"n_envs": args.robots})
    venv = VecMonitor(BatchedVecEnv(hp.n_envs, seed=args.seed, env_id=ENV), str(out / "monitor.csv"),
                      info_keywords=("is_success",))  # the task's own rewards
    if args.proximity:
        venv = ProximityPenalty(venv, args.proximity, args.margin)
    if args.residual:
        venv = ResidualOnPD(venv, args.residual)
    venv = VecNormalize(venv, gamma=hp.kwargs["gamma"])  # for both recipes, as the v1 section's normalize: true
    model = PPO(hp.policy, venv, seed=args.seed, policy_kwargs={"log_std_init": log_std}, device="cpu", verbose=0,
                **hp.build(torch))
    pd = WaypointPD(get_spec(ENV).make_config())

    def policy(obs: np.ndarray) -> np.ndarray:
        a, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        if args.residual:
            a = pd(obs) + args.residual * a
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    curve = []
    last = None

    def evaluate_now() -> None:
        nonlocal last
        last = evaluate(policy, args.episodes, 10_000, env_id=ENV, reset_policy=pd.reset)
        summary = last.summary
        curve.append({"timesteps": int(model.num_timesteps), "safe_success_rate": summary["safe_success_rate"],
                      "mean_plants_damaged": summary["mean_plants_damaged"],
                      # the rate of the last update (SB3 sets it after each rollout, from the progress so far)
                      "learning_rate": model.policy.optimizer.param_groups[0]["lr"]})
        print(json.dumps(curve[-1]), flush=True)

    # PPO learns in whole rollouts: each evaluation follows the first rollout that ends at least
    # --eval-every steps after the previous one, and the run ends with the one at or past --timesteps
    # (where the first experiments, run as successive learn(eval_every) calls, evaluated). One learn()
    # call over all of them, so that a decaying learning rate falls to 0 once, at the end.
    rollout = hp.kwargs["n_steps"] * hp.n_envs
    ends = [0]
    while ends[-1] < args.timesteps:
        ends.append(-(-(ends[-1] + args.eval_every) // rollout) * rollout)
    t0 = time.process_time()
    imitation = None
    if args.imitate:
        imitation = imitate_pd(model, venv, args.imitate, args.imitate_epochs, args.seed)
        print(json.dumps(imitation), flush=True)
        evaluate_now()
    model.learn(ends[-1], callback=EvaluateAt(ends[1:-1], evaluate_now))
    evaluate_now()
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    last.to_csv(out / "episodes.csv")
    last.to_summary_json(out / "summary.json", env=ENV, policy=str(out), camera="geometric", seed=10_000,
                            ablate=[], ablate_scope=None, layout=str(get_spec(ENV).make_config().layout))
    (out / "experiment.json").write_text(json.dumps({
        "command": "python scripts/v1_learning_experiments.py " + " ".join(argv),
        "recipe": args.recipe, "n_envs": hp.n_envs, "residual": args.residual, "proximity": args.proximity,
        "margin": args.margin, "imitation": imitation, "log_std_init": log_std,
        "seed": args.seed, "episodes": args.episodes, "cpu_time_s": time.process_time() - t0, "curve": curve,
    }, indent=2))
    print(f"wrote {out / 'experiment.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
