"""Hyperparameter files in rl-baselines3-zoo's format: ``fourws train --hyperparams FILE.yml``.

A file maps environment ids to sections (``FILE[env_id]``, else its ``default``
section) of keyword arguments of the algorithm, plus rl-zoo's own keys:

* ``n_envs``: robots stepped together; ``n_timesteps``: the run's length when
  ``--timesteps`` is not given; ``policy``: ``MlpPolicy``;
* ``normalize``: ``true``, ``false`` or a string dict of VecNormalize's arguments
  (``"{'norm_obs': True, 'norm_reward': False}"``);
* ``policy_kwargs``: a mapping or a string dict (``"dict(net_arch=[64, 64],
  activation_fn=nn.ReLU)"``), read without ``eval``: only literals, ``dict(...)`` and
  ``nn.NAME`` / ``th.nn.NAME`` / ``th.optim.NAME`` are accepted;
* ``lin_X`` as ``learning_rate``, ``clip_range`` or ``clip_range_vf``: a schedule
  falling linearly from X to 0 over the run;
* ``noise_type`` (``normal`` or ``ornstein-uhlenbeck``) and ``noise_std``: action noise
  (TD3, SAC).

As in rl-zoo, ``n_steps`` is per robot. The shipped files
(``fourws/rl/hyperparams/ALGO.yml``, :func:`default_file`) are the defaults of ``fourws
train``. Files are read with ``yaml.safe_load``; ``--set key=value`` overrides a key
(the value read as a YAML scalar: ``--set learning_rate=1e-4``, ``--set
normalize=true``). Unknown keys and values of the wrong type are refused in one line.
"""

from __future__ import annotations

import ast
import copy
import inspect
import re
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

from fourws.rl.constants import ALGOS
from fourws.rl.policies import sb3_class
from fourws.sim.validation import ConfigError, import_extra

__all__ = ["EXPECTED_STEPS_PER_S", "Hyperparams", "default_file", "expected_seconds", "load_file",
           "parse_overrides", "parse_policy_kwargs", "read_section", "resolve"]

EXPECTED_STEPS_PER_S = {"ppo": 750.0, "a2c": 1600.0, "sac": 26.0, "td3": 26.0}
"""Training speed of each algorithm on CropRowNav-v0 with its default hyperparameters and
8 robots for PPO and A2C (2 shared CPU cores, the runs of docs/reproduce.md), timesteps per
second."""
#: The share of PPO's time with 8 robots spent collecting rollouts, which cost per batched
#: step and so shrink as 8 / n_envs; the gradient steps cost per sample (a fixed batch size).
#: From the CropRowNav-v1 runs of docs/results.md: 19-24 min per 1M steps with 8 robots,
#: 7-8 min with 64.
PPO_ROLLOUT_SHARE = 0.76

#: rl-zoo keys that are not arguments of the algorithm.
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "policy_kwargs", "noise_type", "noise_std")
#: rl-zoo keys fourws train does not support.
UNSUPPORTED = ("env_wrapper", "frame_stack", "callback", "vec_env_wrapper", "monitor_kwargs", "normalize_kwargs",
               "eval_env_wrapper", "post_process")
#: Arguments fourws train sets itself.
RESERVED = ("env", "seed", "verbose", "tensorboard_log", "device", "_init_setup_model", "action_noise")
SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")
POLICIES = ("MlpPolicy",)
NOISE_TYPES = ("normal", "ornstein-uhlenbeck")
NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon")


def default_file(algo: str) -> Path:
    """The shipped hyperparameter file of ``algo`` (``fourws/rl/hyperparams/ALGO.yml``)."""
    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    return Path(str(files("fourws.rl") / "hyperparams" / f"{algo}.yml"))


def load_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a hyperparameter file (``yaml.safe_load``): environment id -> section.

    Raises:
        FileNotFoundError: no file at ``path``.
        ConfigError: not YAML, or not a mapping of ids to mappings.
    """
    yaml = import_extra("yaml", "rl", "hyperparameter files")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no hyperparameter file {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} is not a YAML file: {' '.join(str(exc).split())}") from exc
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ConfigError(f"{path} must map environment ids to sections of hyperparameters (rl-zoo's format)")
    return data


def read_section(path: str | Path, env_id: str) -> dict[str, Any]:
    """The section of ``env_id`` in the file (else its ``default`` section).

    Raises:
        ConfigError: the file has neither.
    """
    data = load_file(path)
    section = data.get(env_id, data.get("default"))
    if section is None:
        raise ConfigError(f"{path} has no section for {env_id} (sections: {', '.join(map(str, data))})")
    return copy.deepcopy(section)


def parse_overrides(items: list[str] | tuple[str, ...] | None) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{key: value}``, each value read as a YAML scalar.

    Raises:
        ConfigError: an item is not ``key=value`` or its value is not YAML.
    """
    yaml = import_extra("yaml", "rl", "hyperparameter overrides")
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ConfigError(f"--set takes key=value (e.g. learning_rate=1e-4), got {item!r}")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError:
            raise ConfigError(f"--set {key}: {text!r} is not a YAML value") from None
        out[key] = value
    return out


# --- string dicts, read without eval ------------------------------------------------------


def _literal(node: ast.AST, what: str, torch: Any) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
        return -node.operand.value  # type: ignore[operator]
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(e, what, torch) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict):
        return {_literal(k, what, torch): _literal(v, what, torch) for k, v in zip(node.keys, node.values)}  # type: ignore[arg-type]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        return {kw.arg: _literal(kw.value, what, torch) for kw in node.keywords if kw.arg}
    if isinstance(node, ast.Attribute):
        dotted = ast.unparse(node)
        parts = dotted.split(".")
        if parts[0] in ("th", "torch"):
            parts = parts[1:]
        if len(parts) == 2 and parts[0] in ("nn", "optim"):
            if torch is None:
                return dotted
            base = torch.nn.Module if parts[0] == "nn" else torch.optim.Optimizer
            obj = getattr(getattr(torch, parts[0]), parts[1], None)
            if isinstance(obj, type) and issubclass(obj, base):
                return obj
        raise ConfigError(f"{what}: {dotted} is not a torch.nn or torch.optim class")
    raise ConfigError(f"{what}: {ast.unparse(node)!r} is not allowed (literals, dict(...), nn.NAME only)")


def _resolve_names(value: Any, what: str, torch: Any) -> Any:
    """``"nn.NAME"`` strings inside a YAML mapping -> the classes."""
    if isinstance(value, dict):
        return {k: _resolve_names(v, what, torch) for k, v in value.items()}
    if isinstance(value, list):
        return [_resolve_names(v, what, torch) for v in value]
    if isinstance(value, str) and re.fullmatch(r"((th|torch)\.)?(nn|optim)\.\w+", value):
        return _literal(ast.parse(value, mode="eval").body, what, torch)
    return value


def parse_policy_kwargs(value: Any, what: str = "policy_kwargs", torch: Any = None) -> dict[str, Any]:
    """A string dict or a mapping -> a dict (``nn.NAME`` resolved to the class if ``torch`` is given).

    Raises:
        ConfigError: not a dict, or it holds anything but literals, ``dict(...)`` and ``nn.NAME``.
    """
    if value is None:
        return {}
    if isinstance(value, dict):
        out = _resolve_names(copy.deepcopy(value), what, torch)
    elif isinstance(value, str):
        try:
            node = ast.parse(value, mode="eval").body
        except SyntaxError:
            raise ConfigError(f"{what}: {value!r} is not a dict") from None
        out = _literal(node, what, torch)
    else:
        raise ConfigError(f"{what} must be a dict or a string dict, got {value!r}")
    if not isinstance(out, dict) or not all(isinstance(k, str) for k in out):
        raise ConfigError(f"{what} must be a dict with string keys, got {value!r}")
    return out


# --- resolution -------------------------------------------------------------------------


@dataclass
class Hyperparams:
    """Hyperparameters of one run, resolved from a file, overrides and ``--n-envs``.

    Attributes:
        algo: the algorithm.
        env_id: the environment.
        source: the file they were read from (``None``: given as a section).
        section: the file's section with the overrides applied (what :func:`resolve`
            rebuilds them from, e.g. on ``--resume``), JSON-ready.
        n_envs: robots stepped together.
        n_timesteps: the file's run length (``None``: not given).
        policy: the policy name.
        normalize: VecNormalize's keyword arguments (``None``: no VecNormalize).
        policy_kwargs: the policy's keyword arguments, as in the file (JSON-ready).
        kwargs: the algorithm's other keyword arguments (JSON-ready; schedules as ``lin_X``).
        noise: ``(type, std)`` of the action noise, or ``None``.
    """

    algo: str
    env_id: str
    source: str | None
    section: dict[str, Any]
    n_envs: int
    n_timesteps: int | None
    policy: str = "MlpPolicy"
    normalize: dict[str, Any] | None = None
    policy_kwargs: Any = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    noise: tuple[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        """What ``run.json`` records (``hyperparams``: the algorithm's arguments as built)."""
        out = dict(self.kwargs)
        if self.noise is not None:
            out["noise_type"], out["noise_std"] = self.noise
        return out

    def build(self, torch: Any, action_dim: int = 1) -> dict[str, Any]:
        """The keyword arguments of the algorithm class: schedules, policy_kwargs and noise built."""
        from stable_baselines3.common.utils import LinearSchedule

        built: dict[str, Any] = {}
        for key, value in self.kwargs.items():
            if key in SCHEDULED and isinstance(value, str):
                built[key] = LinearSchedule(float(value.removeprefix("lin_")), 0.0, 1.0)
            else:
                built[key] = value
        if self.policy_kwargs:
            built["policy_kwargs"] = parse_policy_kwargs(self.policy_kwargs, torch=torch)
        if self.noise is not None:
            import numpy as np
            from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

            cls = NormalActionNoise if self.noise[0] == "normal" else OrnsteinUhlenbeckActionNoise
            built["action_noise"] = cls(np.zeros(action_dim), self.noise[1] * np.ones(action_dim))
        return built


def _number(key: str, value: Any, integer: bool) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"hyperparameter {key} must be a number, got {value!r}")
    if integer:
        if float(value) != int(value):
            raise ConfigError(f"hyperparameter {key} must be an integer, got {value!r}")
        return int(value)
    return value


def _normalize(value: Any) -> dict[str, Any] | None:
    if value is None or value is False:
        return None
    if value is True:
        return {}
    kwargs = parse_policy_kwargs(value, "normalize")
    unknown = sorted(set(kwargs) - set(NORMALIZE_KEYS))
    if unknown:
        raise ConfigError(f"normalize: unknown VecNormalize option(s) {unknown} (known: {', '.join(NORMALIZE_KEYS)})")
    return kwargs


def resolve(algo: str, env_id: str, file: str | Path | None = None, overrides: dict[str, Any] | None = None,
            n_envs: int | None = None, section: dict[str, Any] | None = None) -> Hyperparams:
    """The hyperparameters of a run of ``algo`` on ``env_id``.

    Args:
        algo: one of :data:`~fourws.rl.constants.ALGOS`.
        env_id: the environment (its section of the file, else the ``default`` section).
        file: a hyperparameter file (``None``: the shipped :func:`default_file`).
        overrides: keys set over the section (``--set``).
        n_envs: robots (``--n-envs``); for PPO the section's steps per update
            (``n_steps * n_envs``) are kept, as the paper's 2048 are.
        section: a section given directly instead of ``file`` (a run's recorded one).

    Raises:
        ConfigError: an unknown key, a value of the wrong type, ``n_envs`` not dividing
            PPO's update, or a file without a section for ``env_id``.
        FileNotFoundError: ``file`` does not exist.
    """
    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {', '.join(ALGOS)}, got {algo!r}")
    source = None
    if section is None:
        path = Path(file) if file is not None else default_file(algo)
        section, source = read_section(path, env_id), str(path)
    section = {**copy.deepcopy(section), **(overrides or {})}
    where = f" ({source})" if source else ""
    for key in section:
        if key in UNSUPPORTED:
            raise ConfigError(f"hyperparameter {key}{where}: rl-zoo's {key} is not supported by fourws train")
        if key in RESERVED:
            raise ConfigError(f"hyperparameter {key}{where} is set by fourws train itself")
    cls = sb3_class(algo, "training")
    signature = inspect.signature(cls.__init__).parameters  # type: ignore[misc]
    unknown = sorted(k for k in section if k not in ZOO_KEYS and (k not in signature or k in ("self", "policy")))
    if unknown:
        raise ConfigError(f"unknown {algo.upper()} hyperparameter(s) {unknown}{where}")

    kwargs: dict[str, Any] = {}
    for key, value in section.items():
        if key in ZOO_KEYS:
            continue
        default = signature[key].default
        if isinstance(value, str) and not value.startswith("lin_"):
            try:  # YAML 1.1 reads 1e-4 (no dot) as a string
                value = float(value) if isinstance(default, (int, float)) or key in SCHEDULED else value
            except ValueError:
                pass
        if key in SCHEDULED and isinstance(value, str):
            if not value.startswith("lin_"):
                raise ConfigError(f"hyperparameter {key} must be a number or lin_X, got {value!r}")
            try:
                float(value.removeprefix("lin_"))
            except ValueError:
                raise ConfigError(f"hyperparameter {key}: {value!r} is not lin_NUMBER") from None
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"hyperparameter {key} must be true or false, got {value!r}")
        elif isinstance(default, (int, float)) and not (key == "train_freq" and isinstance(value, (list, tuple))):
            if not (value is None and key in ("clip_range_vf", "target_kl")):
                value = _number(key, value, integer=isinstance(default, int) and not isinstance(default, float)
                                and key not in SCHEDULED)
        kwargs[key] = value

    policy = section.get("policy", "MlpPolicy")
    if policy not in POLICIES:
        raise ConfigError(f"policy must be one of {', '.join(POLICIES)} (fourws observations are flat), "
                          f"got {policy!r}")
    file_envs = _number("n_envs", section.get("n_envs", 1), integer=True)
    if file_envs < 1:
        raise ConfigError(f"n_envs must be >= 1, got {file_envs}")
    n_timesteps = section.get("n_timesteps")
    if n_timesteps is not None:
        n_timesteps = _number("n_timesteps", n_timesteps, integer=True)
    use_envs = file_envs if n_envs is None else n_envs
    if algo == "ppo" and "n_steps" in kwargs and use_envs != file_envs:
        update = kwargs["n_steps"] * file_envs
        if update % use_envs:
            raise ConfigError(f"n_envs={use_envs} must divide PPO's {update} steps per update")
        kwargs["n_steps"] = update // use_envs
    noise = None
    if "noise_type" in section or "noise_std" in section:
        kind = section.get("noise_type", "normal")
        if kind not in NOISE_TYPES:
            raise ConfigError(f"noise_type must be one of {', '.join(NOISE_TYPES)}, got {kind!r}")
        noise = (kind, float(_number("noise_std", section.get("noise_std", 0.1), integer=False)))
    policy_kwargs = section.get("policy_kwargs")
    parse_policy_kwargs(policy_kwargs)  # refused now, not when the model is built
    return Hyperparams(algo=algo, env_id=env_id, source=source, section=section, n_envs=use_envs,
                       n_timesteps=n_timesteps, policy=policy, normalize=_normalize(section.get("normalize")),
                       policy_kwargs=policy_kwargs, kwargs=kwargs, noise=noise)


def expected_seconds(algo: str, timesteps: int, n_envs: int = 8) -> float:
    """Rough wall time of ``timesteps`` of training with ``n_envs`` robots
    (:data:`EXPECTED_STEPS_PER_S`, :data:`PPO_ROLLOUT_SHARE`), s."""
    seconds = timesteps / EXPECTED_STEPS_PER_S[algo]
    if algo == "ppo":
        seconds *= 1 - PPO_ROLLOUT_SHARE + PPO_ROLLOUT_SHARE * 8 / n_envs
    return seconds
