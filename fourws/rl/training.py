"""Training with stable-baselines3 (the ``rl`` extra): ``fourws train``.

Hyperparameters are files in rl-baselines3-zoo's format (:mod:`fourws.rl.hyperparams`):
the shipped ``fourws/rl/hyperparams/ALGO.yml`` by default, or ``--hyperparams FILE.yml``,
with ``--set key=value`` overrides. PPO uses the paper's table (:data:`HYPERPARAMS`:
learning rate 3e-4, 2048 steps per update, batch 64, 10 epochs, gamma 0.99, GAE lambda
0.95, clip 0.2); for ``CropRowNav-v0`` the 2048 steps of an update are collected from
``n_envs`` robots of the natively batched environment (2048 / n_envs steps each), which
is faster than one environment and keeps the paper's update size. SAC, TD3 and A2C use
stable-baselines3's defaults except where noted.

A run directory holds ``model.zip``, ``run.json`` (algorithm, seed, timesteps, the
resolved hyperparameters, the environment options and package versions: everything
needed to rerun it), ``monitor.csv`` (one line per finished episode), TensorBoard logs
in ``tb/``, and if asked ``vecnormalize.pkl`` (``normalize: true``), ``checkpoints/``
and ``evaluations.csv`` (the periodic evaluation, also in TensorBoard under ``eval/``).
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import time
from pathlib import Path
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import fourws
from fourws.envs.spec import SPECS
from fourws.rl import hyperparams as hp_files
from fourws.rl import policies
from fourws.rl.constants import ALGOS
from fourws.rl.policies import ObsNormalization, find_vecnormalize, load_model, read_run_json, sb3_class, sha256_file
from fourws.rl.runs import RUN_FILES, atomic_path, atomic_write_text, check_writable_dir, prepare_run_dir
from fourws.sim.validation import ConfigError, check_int, import_extra

__all__ = ["ALGOS", "DEFAULT_EVAL_EPISODES", "DEFAULT_EVAL_SEED", "DEFAULT_N_ENVS", "HYPERPARAMS", "MAX_N_ENVS", "TrainingInterrupted", "check_env",
           "load_policy", "ship", "train", "train_command"]

HYPERPARAMS: dict[str, dict[str, Any]] = {
    # What the shipped files fourws/rl/hyperparams/ALGO.yml hold (tests/test_hyperparams.py
    # holds them to it); PPO's n_steps here is per update, the file's per robot (of 8).
    # The paper's table ("PPO Hyperparameters").
    "ppo": {"learning_rate": 3e-4, "n_steps": 2048, "batch_size": 64, "n_epochs": 10, "gamma": 0.99,
            "gae_lambda": 0.95, "clip_range": 0.2},
    # stable-baselines3 defaults, with a shorter warm-up so short runs learn at all.
    "sac": {"learning_rate": 3e-4, "buffer_size": 300_000, "batch_size": 256, "gamma": 0.99, "tau": 0.005,
            "learning_starts": 5_000, "train_freq": 1, "gradient_steps": 1},
    "td3": {"learning_rate": 1e-3, "buffer_size": 300_000, "batch_size": 256, "gamma": 0.99, "tau": 0.005,
            "learning_starts": 5_000, "train_freq": 1, "gradient_steps": 1, "action_noise_sigma": 0.1},
    "a2c": {"learning_rate": 7e-4, "n_steps": 5, "gamma": 0.99, "gae_lambda": 1.0, "ent_coef": 0.0},
}

#: Robots per batched environment used by default for each algorithm.
DEFAULT_N_ENVS = {"ppo": 8, "sac": 1, "td3": 1, "a2c": 8}

MAX_N_ENVS = 1024
"""Most robots one training run steps together (each costs memory and a share of every update)."""

DEFAULT_EVAL_SEED = 50_000
"""First episode seed of the periodic evaluation (held out: evaluations use 10 000+, 30 000+)."""

DEFAULT_EVAL_EPISODES = 20
"""Episodes of each periodic evaluation."""

VECNORMALIZE_FILE = "vecnormalize.pkl"
EVALUATIONS_FILE = "evaluations.csv"
_EXTRA_FILES = (VECNORMALIZE_FILE, EVALUATIONS_FILE)


def _algo_class(algo: str):
    return sb3_class(algo, "training")  # imports torch: only when a model is built


class TrainingInterrupted(KeyboardInterrupt):
    """Training was interrupted (Ctrl-C); the model so far, ``run.json`` and the logs were saved.

    Attributes:
        model_path: the saved ``model.zip``.
        timesteps: environment steps done before the interruption.
    """

    def __init__(self, model_path: Path, timesteps: int) -> None:
        super().__init__(f"training interrupted after {timesteps} timesteps; saved {model_path}")
        self.model_path = model_path
        self.timesteps = timesteps


def _make_venv(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any], monitor_path: Path | None):
    """Robots to train on: the native vector env of a fourws environment, else ``n_envs`` Python envs."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from fourws.rl.sb3 import BatchedVecEnv  # imports stable-baselines3

    if env_id in SPECS:
        venv = BatchedVecEnv(n_envs, seed=seed, env_id=env_id, **env_kwargs)
    else:
        venv = DummyVecEnv([lambda: gym.make(env_id, **env_kwargs) for _ in range(n_envs)])
        venv.seed(seed)
    return VecMonitor(venv, str(monitor_path) if monitor_path else None, info_keywords=("is_success",))


def check_env(env_id: Any, env_kwargs: Any) -> dict[str, Any]:
    """Refuse an unknown ``env_id`` or options that are not its own, before any work; returns the options.

    Raises:
        ConfigError: ``env_id`` is not registered, or ``env_kwargs`` is not a dict of its options.
    """
    if not isinstance(env_kwargs, dict):
        raise ConfigError(f"env_kwargs must be a dict (a JSON object), got {env_kwargs!r}")
    if not isinstance(env_id, str):
        raise ConfigError(f"env_id must be a string, got {env_id!r}")
    if env_id in SPECS:
        try:
            SPECS[env_id].make_config(**env_kwargs)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"env_kwargs {json.dumps(env_kwargs)} are not valid for {env_id}: {exc}") from exc
        return dict(env_kwargs)
    try:
        gym.spec(env_id)
    except gym.error.Error:
        raise ConfigError(f"unknown environment {env_id!r}: fourws environments are {', '.join(SPECS)} "
                          "(other Gymnasium ids must be registered, e.g. 'module:Env-v0')") from None
    return dict(env_kwargs)


def _quote(text: str) -> str:
    import shlex

    return shlex.quote(text)


def train_command(algo: str, env_id: str, timesteps: int, seed: int, n_envs: int, env_kwargs: dict[str, Any],
                  out: Path, hyperparams: str | Path | None = None, overrides: dict[str, Any] | None = None,
                  init: str | Path | None = None, trusted: bool = False) -> str:
    """The ``fourws train`` command that reproduces a run (env options, hyperparameters and start included)."""
    cmd = (f"fourws train --algo {algo} --env {_quote(env_id)} --timesteps {timesteps} --seed {seed} "
           f"--n-envs {n_envs}")
    if env_kwargs:
        cmd += f" --env-kwargs {_quote(json.dumps(env_kwargs, sort_keys=True))}"
    if hyperparams is not None:
        cmd += f" --hyperparams {_quote(str(hyperparams))}"
    for key, value in (overrides or {}).items():
        text = value if isinstance(value, str) else json.dumps(value)
        cmd += f" --set {_quote(f'{key}={text}')}"
    if init is not None:
        cmd += f" --init {_quote(str(init))}" + (" --trust" if trusted else "")
    return cmd + f" --out {_quote(str(out))}"


def train(
    algo: str = "ppo",
    env_id: str = "fourws/CropRowNav-v0",
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path = "runs/ppo",
    n_envs: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = True,
    threads: int = 1,
    overwrite: bool = False,
    resume: bool = False,
    checkpoint_every: int | None = None,
    hyperparams: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    eval_every: int | None = None,
    eval_episodes: int = DEFAULT_EVAL_EPISODES,
    eval_seed: int = DEFAULT_EVAL_SEED,
    on_start: Callable[[dict[str, Any]], None] | None = None,
    init: str | Path | None = None,
    trusted: bool = False,
) -> Path:
    """Train ``algo`` on ``env_id`` and save the run; returns the model path.

    Everything is checked before any work: the algorithm, the counts, the environment
    and its options, and that ``out`` can be written and holds no earlier run. Files
    are written atomically. If training fails, a run directory created here is removed
    again; on Ctrl-C the model so far, ``run.json`` (with ``"interrupted": true``) and
    the logs are saved and :class:`TrainingInterrupted` is raised.

    Args:
        algo: one of :data:`ALGOS`.
        env_id: a registered environment id.
        timesteps: environment steps in total (over all robots), >= 1; None: the
            hyperparameter file's ``n_timesteps`` (with ``resume``: the run's own target).
        seed: seeds the environments (robot i of the batch gets ``seed + i``) and torch.
        out: run directory (created).
        n_envs: robots stepped together (>= 1); default the file's ``n_envs``
            (:data:`DEFAULT_N_ENVS` in the shipped files). PPO keeps the file's steps per update.
        env_kwargs: environment options (``NavConfig`` / ``RowTrackingConfig`` fields).
        progress_bar: show a tqdm/rich progress bar.
        threads: CPU threads of torch and of OpenCV's image warps (1 is fastest for
            these small networks, and lets runs share the cores).
        overwrite: replace the run already in ``out`` (else it is refused).
        resume: continue the run in ``out`` up to ``timesteps`` in total, from its newest
            model (``model.zip`` or ``checkpoints/model_STEPS.zip``); the run's own
            ``run.json`` gives the algorithm, environment, options, seed and ``n_envs``
            (the arguments are ignored). Weights and optimiser state are loaded without
            unpickling; SAC's and TD3's replay buffers are not saved, so they start
            empty, and the environments are reseeded with ``seed + timesteps done``.
        checkpoint_every: also save ``checkpoints/model_STEPS.zip`` every this many
            timesteps (None: only at the end and on Ctrl-C).
        hyperparams: a hyperparameter file in rl-zoo's format (None: the shipped
            ``fourws/rl/hyperparams/ALGO.yml``); see :mod:`fourws.rl.hyperparams`.
        overrides: hyperparameters set over the file's (``--set``), e.g.
            ``{"learning_rate": "lin_3e-4", "normalize": True}``. With ``normalize`` the
            VecNormalize statistics are saved as ``vecnormalize.pkl`` (a pickle).
        eval_every: evaluate the deterministic policy every this many timesteps on
            ``eval_episodes`` episodes seeded ``eval_seed`` onwards (the same ones each
            time), logging ``eval/success_rate``, ``eval/safe_success_rate`` (no plant
            damaged) and ``eval/mean_plants_damaged`` to TensorBoard and ``evaluations.csv``
            (None: never; fourws environments only).
        on_start: called once everything is checked, just before training, with
            ``timesteps``, ``timesteps_from_file`` (not given: the file's), ``n_envs``,
            ``hyperparams_file`` and ``expected_s`` (rough wall time, s).
        init: fine-tune: start from the weights of this trained policy (a shipped name,
            a run directory or a ``model.zip`` of ``algo`` with the same observation and
            action spaces) instead of random ones; see :func:`_init_source`. The new run
            counts its ``timesteps`` from 0 and records the policy and its hash.
        trusted: allow unpickling the VecNormalize statistics of an ``init`` run
            directory (a shipped policy keeps them as plain data).

    Raises:
        ConfigError: a bad argument, an unknown environment or option, ``n_envs`` not
            dividing PPO's update, ``out`` not writable or holding a run (or, with
            ``resume``, holding none), nothing left to train, a bad hyperparameter, or an
            ``init`` policy that does not fit (another algorithm, other spaces, or
            observation normalisation where the hyperparameters have none, or the reverse).
        FileNotFoundError: no ``hyperparams`` file, or no ``init`` policy.
        UntrustedFileError: ``init`` needs unpickling and ``trusted`` is False.
        MissingExtraError: the ``rl`` extra (torch, stable-baselines3) is missing.
        TrainingInterrupted: Ctrl-C; the run so far was saved.
    """
    done, start_from = 0, None
    if resume and init is not None:
        raise ConfigError("resume continues the run in out and init starts a new one from a policy: pass one of them")
    if resume:
        if overwrite:
            raise ConfigError("resume continues the run in out and overwrite replaces it: pass one of them")
        meta = read_run_json(Path(out) / "run.json") if (Path(out) / "run.json").is_file() else None
        if meta is None:
            raise ConfigError(f"nothing to resume: {out} has no run.json (is it a `fourws train` run directory?)")
        try:
            algo, env_id, seed, n_envs = meta["algo"], meta["env_id"], meta["seed"], meta["n_envs"]
            env_kwargs = meta.get("env_kwargs", {})
        except KeyError as exc:
            raise ConfigError(f"{Path(out) / 'run.json'} records no {exc}: cannot resume it") from exc
        done, start_from = _latest_checkpoint(Path(out), meta)
        if timesteps is None:
            timesteps = meta.get("timesteps")  # type: ignore[union-attr, index]
    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    if n_envs is not None:
        n_envs = check_int("n_envs", n_envs, low=1, high=MAX_N_ENVS)
    if resume and isinstance(meta.get("hyperparams_config"), dict):  # type: ignore[union-attr, index]
        hp = hp_files.resolve(algo, env_id, section=meta["hyperparams_config"], n_envs=n_envs)  # type: ignore[union-attr, index]
        hp.source, hyperparams = meta.get("hyperparams_file"), meta.get("hyperparams_file")  # type: ignore[union-attr, index]
        overrides = meta.get("hyperparams_set") or None  # type: ignore[union-attr, index]  # recorded in the command again, already in the section
        if hp.normalize is not None:
            raise ConfigError(f"the run in {out} was trained with normalize: resuming it is not supported "
                              f"(its statistics, {VECNORMALIZE_FILE}, are a pickle)")
    else:
        if overrides is not None and not isinstance(overrides, dict):
            raise ConfigError(f"overrides must be a dict, got {overrides!r}")
        hp = hp_files.resolve(algo, env_id, hyperparams, overrides, n_envs)
    from_file = timesteps is None
    if timesteps is None:
        if hp.n_timesteps is None:
            raise ConfigError(f"no timesteps given and {hp.source} has no n_timesteps for {env_id}")
        timesteps = hp.n_timesteps
    timesteps = check_int("timesteps", timesteps, low=1)
    if resume and timesteps <= done:
        raise ConfigError(f"the run in {out} already has {done} timesteps: give a larger total --timesteps to resume")
    seed = check_int("seed", seed, low=0, high=2**32 - 1)
    n_envs = check_int("n_envs", hp.n_envs, low=1, high=MAX_N_ENVS)
    threads = check_int("threads", threads, low=1)
    if checkpoint_every is not None:
        checkpoint_every = check_int("checkpoint_every", checkpoint_every, low=1)
    evaluation = None
    if eval_every is not None:
        if env_id not in SPECS:
            raise ConfigError(f"eval_every evaluates fourws environments ({', '.join(SPECS)}), not {env_id}")
        evaluation = {"every": check_int("eval_every", eval_every, low=1),
                      "episodes": check_int("eval_episodes", eval_episodes, low=1),
                      "seed": check_int("eval_seed", eval_seed, low=0, high=2**32 - 1 - eval_episodes)}
    env_kwargs = check_env(env_id, {} if env_kwargs is None else env_kwargs)
    start = _init_source(init, algo, env_id, env_kwargs, hp, trusted) if init is not None else None
    sb3 = import_extra("stable_baselines3", "rl", "training")
    torch = import_extra("torch", "rl", "training")
    if resume:
        out, created = check_writable_dir(out, "run directory"), False
    else:
        out, created = prepare_run_dir(out, overwrite)
        for name in _EXTRA_FILES:  # left by an earlier run that --overwrite replaces
            (out / name).unlink(missing_ok=True)
    if on_start is not None:
        on_start({"timesteps": timesteps - done, "timesteps_from_file": from_file, "n_envs": n_envs,
                  "hyperparams_file": hp.source,
                  "expected_s": hp_files.expected_seconds(algo, timesteps - done, n_envs)})
    try:
        return _train(sb3, torch, algo, env_id, timesteps, seed, out, n_envs, env_kwargs, hp, progress_bar,
                      threads, checkpoint_every, done, start_from, evaluation, hyperparams, overrides, start)
    except TrainingInterrupted:
        raise
    except BaseException:
        if resume:  # the run being resumed is left as it was
            (out / _RESUME_MONITOR).unlink(missing_ok=True)
            raise
        # A failed run leaves nothing that looks like a run.
        if created:
            shutil.rmtree(out, ignore_errors=True)
        else:
            for name in (*RUN_FILES, *_EXTRA_FILES):
                target = out / name
                shutil.rmtree(target, ignore_errors=True) if target.is_dir() else target.unlink(missing_ok=True)
        raise


_RESUME_MONITOR = "resume.monitor.csv"


def _init_source(init: str | Path, algo: str, env_id: str, env_kwargs: dict[str, Any], hp: Any,
                 trusted: bool) -> tuple[policies.PolicySource, ObsNormalization | None]:
    """The policy a fine-tuning run starts from, and its observation normalisation; checked before any work.

    Its weights are loaded without unpickling (as when resuming). VecNormalize's
    observation statistics carry over, so that the network sees its inputs scaled as
    it learned them; they keep being updated, weighted as if gathered over the source
    run's timesteps. The reward statistics are not kept with a policy and start anew.
    """
    source = policies.resolve(init, env_id)
    if source.kind != "sb3" or source.path is None:
        raise ConfigError(f"init must be a trained stable-baselines3 policy (a shipped name, a run directory or a "
                          f"model.zip), got {str(init)!r}")
    if source.algo is not None and source.algo != algo:
        raise ConfigError(f"init {str(init)!r} is a {source.algo.upper()} policy: it cannot start a {algo.upper()} run")
    if env_id in SPECS:
        spec = SPECS[env_id]
        size = sum(b.size for b in spec.obs_blocks(spec.make_config(**env_kwargs)))
        shape = (policies.read_archive_data(source.path).get("observation_space") or {}).get("_shape")
        if isinstance(shape, list) and shape != [size]:
            raise ConfigError(f"init {str(init)!r} observes {shape} entries and {env_id} with these options {size}: "
                              f"it cannot start this run")
    norm = policies.obs_normalization(source, trusted=trusted)
    normalizes = hp.normalize is not None and hp.normalize.get("norm_obs", True)
    if (norm is not None) != bool(normalizes):
        raise ConfigError(f"init {str(init)!r} was trained {'with' if norm is not None else 'without'} observation "
                          f"normalisation and the hyperparameters of {env_id} {'have' if normalizes else 'have no'} "
                          f"normalize: set normalize to match")
    return source, norm


def _latest_checkpoint(out: Path, meta: dict[str, Any]) -> tuple[int, Path]:
    """The newest saved model of a run: (its timesteps, its path)."""
    candidates: list[tuple[int, Path]] = []
    if (out / "model.zip").is_file():
        candidates.append((int(meta.get("timesteps_done", meta.get("timesteps", 0))), out / "model.zip"))
    for p in (out / "checkpoints").glob("model_*.zip"):
        steps = p.stem.removeprefix("model_")
        if steps.isdigit():
            candidates.append((int(steps), p))
    if not candidates:
        raise ConfigError(f"nothing to resume: {out} has no model.zip and no checkpoints/model_STEPS.zip")
    return max(candidates, key=lambda c: c[0])


def _checkpoint_callback(out: Path, every: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class Checkpoint(BaseCallback):
        """Saves ``checkpoints/model_STEPS.zip`` (and ``vecnormalize_STEPS.pkl``) every ``every`` timesteps."""

        def _init_callback(self) -> None:
            self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            if self.model.num_timesteps - self.last >= every:
                self.last = self.model.num_timesteps
                (out / "checkpoints").mkdir(exist_ok=True)
                with atomic_path(out / "checkpoints" / f"model_{self.model.num_timesteps}.zip") as tmp:
                    self.model.save(tmp)
                vecnormalize = self.model.get_vec_normalize_env()
                if vecnormalize is not None:
                    with atomic_path(out / "checkpoints" / f"vecnormalize_{self.model.num_timesteps}.pkl") as tmp:
                        vecnormalize.save(str(tmp))
            return True

    return Checkpoint()


EVAL_COLUMNS = ("timesteps", "episodes", "success_rate", "safe_success_rate", "mean_plants_damaged")


def _eval_callback(out: Path, env_id: str, env_kwargs: dict[str, Any], every: int, episodes: int, seed: int):
    """Evaluates the deterministic policy on the same held-out seeds every ``every`` timesteps."""
    from stable_baselines3.common.callbacks import BaseCallback

    from fourws.rl.evaluation import evaluate

    class Evaluation(BaseCallback):
        def _init_callback(self) -> None:
            self.last = self.model.num_timesteps
            self.rows: list[dict[str, Any]] = []
            if (out / EVALUATIONS_FILE).is_file():  # a resumed run keeps its earlier evaluations
                lines = (out / EVALUATIONS_FILE).read_text().splitlines()[1:]
                self.rows = [dict(zip(EVAL_COLUMNS, line.split(","))) for line in lines if line]

        def _on_step(self) -> bool:
            if self.model.num_timesteps - self.last >= every:
                self.last = self.model.num_timesteps
                self.evaluate()
            return True

        def evaluate(self) -> None:
            model, vecnormalize = self.model, self.model.get_vec_normalize_env()

            def policy(obs: np.ndarray) -> np.ndarray:
                if vecnormalize is not None:
                    obs = vecnormalize.normalize_obs(obs)
                return model.predict(obs, deterministic=True)[0]

            result = evaluate(policy, episodes=episodes, seed=seed, env_id=env_id, env_kwargs=env_kwargs,
                              batch=min(episodes, 16))
            eps = result.episodes
            damaged = [float(e.get("plants_damaged", 0)) for e in eps]
            row = {"timesteps": int(model.num_timesteps), "episodes": len(eps),
                   "success_rate": float(np.mean([bool(e["success"]) for e in eps])),
                   "safe_success_rate": float(np.mean([bool(e["success"]) and d == 0 for e, d in zip(eps, damaged)])),
                   "mean_plants_damaged": float(np.mean(damaged))}
            self.rows.append(row)
            for key in EVAL_COLUMNS[2:]:
                self.logger.record(f"eval/{key}", row[key])
            self.logger.record("time/total_timesteps", row["timesteps"], exclude="tensorboard")
            self.logger.dump(row["timesteps"])
            lines = [",".join(EVAL_COLUMNS)] + [",".join(str(r[c]) for c in EVAL_COLUMNS) for r in self.rows]
            atomic_write_text(out / EVALUATIONS_FILE, "\n".join(lines) + "\n")

    return Evaluation()


def _train(sb3, torch, algo, env_id, timesteps, seed, out, n_envs, env_kwargs, hp, progress_bar, threads,
           checkpoint_every=None, done=0, start_from=None, evaluation=None, hyperparams=None, overrides=None,
           init=None):
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    import cv2

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    source, norm = init if init is not None else (None, None)
    monitor = out / (_RESUME_MONITOR if start_from is not None else "monitor.csv")
    # A resumed run draws new episodes: its robots are reseeded past the ones already used.
    venv = _make_venv(env_id, n_envs, seed + done, env_kwargs, monitor)
    if hp.normalize is not None:  # outside the monitor, which logs the true rewards
        venv = VecNormalize(venv, **{"gamma": hp.kwargs.get("gamma", 0.99), **hp.normalize})
    params = hp.to_json()
    try:
        try:
            built = hp.build(torch, int(np.prod(venv.action_space.shape)))
            model = _algo_class(algo)(hp.policy, venv, seed=seed + done, verbose=0, tensorboard_log=str(out / "tb"),
                                      device="cpu", **built)
        except (AssertionError, TypeError, ValueError) as exc:
            raise ConfigError(f"{algo.upper()} refuses the hyperparameters {json.dumps(params, default=str)}: "
                              f"{' '.join(str(exc).split()) or type(exc).__name__}") from exc
        if start_from is not None:
            # Policy and optimiser state dicts, read with torch.load(weights_only=True): nothing is unpickled.
            model.set_parameters(str(start_from), exact_match=True, device="cpu")
            model.num_timesteps = done
        if source is not None:
            _load_init(model, venv, source, norm)
        callbacks = []
        if checkpoint_every:
            callbacks.append(_checkpoint_callback(out, checkpoint_every))
        if evaluation is not None:
            callbacks.append(_eval_callback(out, env_id, env_kwargs, evaluation["every"], evaluation["episodes"],
                                            evaluation["seed"]))
        t0 = time.perf_counter()
        interrupted = False
        try:
            model.learn(total_timesteps=timesteps - done, progress_bar=progress_bar, tb_log_name=algo,
                        callback=CallbackList(callbacks) if callbacks else None,
                        reset_num_timesteps=start_from is None)
        except KeyboardInterrupt:
            interrupted = True
        wall = time.perf_counter() - t0
        model_path = out / "model.zip"
        with atomic_path(model_path) as tmp:
            model.save(tmp)
        if hp.normalize is not None:
            with atomic_path(out / VECNORMALIZE_FILE) as tmp:
                venv.save(str(tmp))
        meta = {
            "algo": algo, "env_id": env_id, "timesteps": timesteps, "timesteps_done": int(model.num_timesteps),
            "interrupted": interrupted, "seed": seed, "n_envs": n_envs, "env_kwargs": env_kwargs,
            "hyperparams": params,
            "steps_per_update": params["n_steps"] * n_envs if "n_steps" in params else None,
            "policy": hp.policy, "policy_kwargs": hp.policy_kwargs, "normalize": hp.normalize,
            "vecnormalize": VECNORMALIZE_FILE if hp.normalize is not None else None,
            "hyperparams_file": hp.source, "hyperparams_set": overrides or {},
            "hyperparams_config": json.loads(json.dumps(hp.section, default=str)),
            "evaluation": evaluation,
            "wall_time_s": wall,
            "versions": {"fourws": fourws.__version__, "stable_baselines3": sb3.__version__,
                         "torch": torch.__version__},
            "command": train_command(algo, env_id, timesteps, seed, n_envs, env_kwargs, out, hyperparams, overrides,
                                     source.spec if source is not None else None,
                                     source is not None and source.shipped is None and norm is not None),
            "model_sha256": sha256_file(model_path),
        }
        if evaluation is not None and (out / EVALUATIONS_FILE).is_file():
            last = (out / EVALUATIONS_FILE).read_text().splitlines()[-1].split(",")
            meta["last_evaluation"] = {k: float(v) for k, v in zip(EVAL_COLUMNS, last)}
        if start_from is not None:
            meta["resumed_from"] = {"file": str(start_from.relative_to(out)), "timesteps": done}
        if source is not None:
            meta["init"] = {"policy": source.spec, "shipped": source.shipped, "model_sha256": sha256_file(source.path),
                            "env_id": source.env_id, "env_kwargs": source.env_kwargs,
                            "timesteps": source.run.get("timesteps_done")}
        atomic_write_text(out / "run.json", json.dumps(meta, indent=2))
    finally:
        venv.close()
    if start_from is not None and (out / _RESUME_MONITOR).is_file():
        append_monitor(out / "monitor.csv", out / _RESUME_MONITOR)
        (out / _RESUME_MONITOR).unlink()
    if interrupted:
        raise TrainingInterrupted(model_path, int(model.num_timesteps))
    return model_path


def _load_init(model: Any, venv: Any, source: policies.PolicySource, norm: ObsNormalization | None) -> None:
    """Put the weights (and observation statistics) of ``source`` into a freshly built ``model``."""
    try:
        model.set_parameters(str(source.path), exact_match=True, device="cpu")  # weights only, as when resuming
    except (RuntimeError, ValueError, KeyError) as exc:
        raise ConfigError(f"init {source.spec!r} does not fit this run's network (its observation or action "
                          f"space, or policy_kwargs, differ): {' '.join(str(exc).split())[:300]}") from exc
    if norm is not None:
        rms = venv.obs_rms
        if rms.mean.shape != norm.mean.shape:
            raise ConfigError(f"init {source.spec!r} normalises {norm.mean.size} observations, this run has "
                              f"{rms.mean.size}")
        rms.mean, rms.var = norm.mean.copy(), norm.var.copy()
        rms.count = float(source.run.get("timesteps_done") or source.run.get("timesteps") or rms.count)


def append_monitor(path: Path, resumed: Path) -> None:
    """Append the episodes of monitor log ``resumed`` to monitor log ``path`` (written anew, atomically).

    Episode times ``t`` (s) count from their own log's ``t_start``; the appended ones are
    shifted to count from ``path``'s, so that stable-baselines3's ``load_results``, which
    orders episodes by time, keeps the resumed run's episodes after the first run's.
    """
    new = resumed.read_text().splitlines(keepends=True)
    if len(new) < 2:
        return
    old = path.read_text() if path.is_file() else ""
    if not old.strip():
        atomic_write_text(path, "".join(new))
        return
    shift = json.loads(new[0][1:])["t_start"] - json.loads(old.splitlines()[0][1:])["t_start"]
    rows = list(csv.DictReader(new[1:]))
    if not rows:
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]), lineterminator="\n")
    for row in rows:
        row["t"] = f"{float(row['t']) + shift:.6f}"
        writer.writerow(row)
    atomic_write_text(path, old + ("" if old.endswith("\n") else "\n") + text.getvalue())


def load_policy(path: str | Path, trusted: bool = False):
    """Load a saved model (``model.zip``, a run directory or a shipped name) without unpickling by default.

    See :func:`fourws.rl.policies.load_model` (this is it, with the older name).

    Raises:
        FileNotFoundError: no model file at ``path``.
        ValueError: the file is not a readable stable-baselines3 model (:class:`ConfigError`),
            or needs unpickling and ``trusted`` is False (:class:`fourws.sim.validation.UntrustedFileError`).
    """
    return load_model(path, trusted=trusted)


def ship(run_dir: str | Path, name: str, eval_results: str | Path | None = None, trusted: bool = False) -> Path:
    """Copy a run's model into the package as ``fourws/policies/NAME.zip`` with ``NAME.json``.

    The JSON keeps the run's ``run.json`` (the seeded command that made it), if given
    the summary of a ``fourws eval`` of it, which the tests hold the policy to, and the
    run's observation normalisation as plain numbers (read from its VecNormalize
    pickle, which needs ``trusted``), so that loading the shipped policy unpickles
    nothing. Returns the path of the JSON.

    Raises:
        FileNotFoundError: the run has no model or no ``run.json``, or ``eval_results`` is missing.
        ValueError: the model does not load, or ``name`` is not a plain name.
        UntrustedFileError: the run has VecNormalize statistics and ``trusted`` is False.
    """
    if not name.isidentifier():
        raise ValueError(f"the policy name must be a plain name such as ppo_croprownav, got {name!r}")
    run_dir = Path(run_dir)
    if not (run_dir / "run.json").is_file():
        raise FileNotFoundError(f"{run_dir} has no run.json (is it a `fourws train` run directory?)")
    load_policy(run_dir)  # refuse to ship something that does not load safely
    meta: dict[str, Any] = {"run": read_run_json(run_dir / "run.json")}
    stats = find_vecnormalize(run_dir / "model.zip")
    normalization = ObsNormalization.from_vecnormalize(stats, trusted=trusted) if stats is not None else None
    if normalization is not None:
        meta["obs_normalization"] = normalization.to_dict()
    if eval_results is not None:
        meta["eval"] = read_run_json(Path(eval_results))["summary"]
    target = policies._policies_dir()  # looked up when called: tests point it elsewhere
    with atomic_path(target / f"{name}.zip") as tmp:
        shutil.copyfile(run_dir / "model.zip", tmp)
        # Recorded so that a damaged or swapped shipped policy is refused when loaded.
        meta["sha256"] = sha256_file(tmp)
    out = target / f"{name}.json"
    atomic_write_text(out, json.dumps(meta, indent=2))
    return out
