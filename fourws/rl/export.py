"""Export a trained policy to ONNX for a robot: ``fourws export POLICY --onnx OUT.onnx``.

The exported graph is the policy network of a stable-baselines3 model (PPO, A2C, SAC,
TD3) and everything ``model.predict(obs, deterministic=True)`` does around it:

* observation normalisation, if the run has VecNormalize statistics
  (``clip((obs - mean) / sqrt(var + eps), -clip_obs, clip_obs)``), folded in;
* PPO / A2C: the Gaussian mean, clipped to the action bounds (``predict`` clips);
* SAC: ``tanh`` of the mean, rescaled from [-1, 1] to the bounds (``predict`` unscales
  squashed actions); TD3: the actor's ``tanh`` output, rescaled the same way.

Input ``obs`` is float32 (batch, obs_dim) with a dynamic batch axis, output ``action``
float32 (batch, act_dim). ``OUT.json`` beside it describes the environment, every
observation entry (offset, meaning, scale), what an action means physically, the
graph's inputs and outputs and where it came from (see docs/deployment.md);
:class:`fourws.rl.onnx_policy.OnnxPolicy` runs the pair with numpy and onnxruntime only.

Nothing heavy is imported with this module: torch, stable-baselines3 and onnx are
imported when an export runs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import fourws
from fourws.envs.spec import SPECS
from fourws.rl.constants import ALGOS, DEFAULT_OPSET, VECNORMALIZE_FILES
from fourws.rl import policies
from fourws.rl.policies import ObsNormalization
from fourws.rl.onnx_policy import FORMAT, OnnxPolicy, _sha256
from fourws.rl.runs import check_writable_dir
from fourws.sim.validation import ConfigError, MissingExtraError

__all__ = [
    "DEFAULT_OPSET", "VECNORMALIZE_FILES", "ExportResult", "ObsNormalization", "OnnxPolicy", "action_description",
    "export_policy", "observation_layout", "resolve_policy",
]

INPUT_NAME = "obs"
OUTPUT_NAME = "action"
#: The export is checked against ``model.predict`` on this many observations ...
VERIFY_SAMPLES = 1000
#: ... and refused if any action differs by more than this (action units).
VERIFY_TOLERANCE = 1e-5

def _require_export_dependencies() -> None:
    """Fail early, naming the extra, if a package the export needs is missing."""
    missing = []
    for name in ("torch", "stable_baselines3", "onnx", "onnxscript", "onnxruntime"):
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        extra = "rl,export" if {"torch", "stable_baselines3"} & set(missing) else "export"
        raise MissingExtraError(f"fourws export needs {', '.join(missing)}, which is not installed: "
                                f'pip install "fourws[{extra}]"', extra, name=missing[0])


def _bounds(values: np.ndarray) -> list[float | None]:
    """Space bounds for JSON, which has no infinity: None for an unbounded entry."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=np.float64).ravel()]


# --- finding the model and what it was trained on ---------------------------------------


def resolve_policy(spec: str | Path) -> Path:
    """The ``model.zip`` that ``spec`` names (:func:`fourws.rl.policies.resolve`).

    ``spec`` is ``"default"`` (the shipped PPO policy), the name of a shipped policy
    (``ppo_croprownav``, ``ppo_rowtracking``), a ``model.zip`` or a run directory.

    Raises:
        FileNotFoundError: ``spec`` names none of these.
    """
    source = policies.resolve(spec)
    if source.kind != "sb3" or source.path is None:
        raise FileNotFoundError(f"no policy at {spec}: POLICY is 'default', a shipped policy name "
                                f"{policies.shipped_names()}, a model.zip or a run directory")
    return source.path


# --- what the observations and actions mean --------------------------------------------


def _fourws_config(env_id: str, env_kwargs: dict[str, Any]):
    if env_id not in SPECS:
        return None
    try:
        return SPECS[env_id].make_config(**env_kwargs)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"environment options {env_kwargs} are not valid for {env_id}: {exc}") from exc


def observation_layout(env_id: str, env_kwargs: dict[str, Any] | None = None,
                       obs_dim: int | None = None) -> list[dict[str, Any]]:
    """The observation blocks of ``env_id``: name, size, offset, meaning, scale and unit.

    An observation entry is ``clip(quantity / scale, -1, 1)`` with the quantity in
    ``unit``; ``scale`` is None where the entry is not a scaled physical quantity
    (one-hot, cos/sin, flags). Environments that are not fourws's get one block
    ``obs`` of ``obs_dim`` entries.
    """
    cfg = _fourws_config(env_id, dict(env_kwargs or {}))
    if cfg is not None:
        blocks = [block.describe() for block in SPECS[env_id].obs_blocks(cfg)]
    else:
        if obs_dim is None:
            raise ValueError(f"{env_id} is not a fourws environment: give obs_dim")
        blocks = [{"name": "obs", "size": obs_dim, "meaning": f"observation of {env_id} (not a fourws environment)",
                   "scale": None, "unit": None}]
    out, offset = [], 0
    for block in blocks:
        out.append({"offset": offset, **block})
        offset += block["size"]
    return out


def action_description(env_id: str, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """What an action in [-1, 1] makes the robot do, in physical units, from the env config."""
    cfg = _fourws_config(env_id, dict(env_kwargs or {}))
    if cfg is None:
        return {"meaning": f"action of {env_id} (not a fourws environment)"}
    return SPECS[env_id].action_description(cfg)


# --- the graph ---------------------------------------------------------------------------


def _actor_module(model: Any, normalization: policies.ObsNormalization | None):
    """A torch module computing ``model.predict(obs, deterministic=True)`` for a batch of obs."""
    import torch
    from stable_baselines3.common.distributions import DiagGaussianDistribution, StateDependentNoiseDistribution
    from stable_baselines3.common.policies import ActorCriticPolicy, BaseModel
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    policy = model.policy
    if not isinstance(policy.action_space, gymnasium.spaces.Box):
        raise ValueError(f"only continuous (Box) action spaces can be exported, the model has {policy.action_space}")
    obs_space = policy.observation_space
    if not isinstance(obs_space, gymnasium.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"only flat Box observations (obs_dim,) can be exported, the model has {obs_space}")
    if isinstance(policy, ActorCriticPolicy):
        if not isinstance(policy.action_dist, (DiagGaussianDistribution, StateDependentNoiseDistribution)):
            raise ValueError(f"unsupported action distribution {type(policy.action_dist).__name__}")
        kind = "actor_critic"
    elif isinstance(policy, SACPolicy):
        kind = "sac"
    elif isinstance(policy, TD3Policy):
        kind = "td3"
    else:
        raise ValueError(f"unsupported policy class {type(policy).__name__}")

    class DeterministicActor(torch.nn.Module):
        """The policy's deterministic action with predict()'s pre- and post-processing."""

        def __init__(self) -> None:
            super().__init__()
            self.policy = policy
            low, high = policy.action_space.low, policy.action_space.high
            self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
            self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))
            # predict() unscales squashed policies (SAC, TD3, gSDE with squash_output)
            # and clips the others.
            self.squash = bool(policy.squash_output)
            self.normalize = normalization is not None
            if normalization is not None:
                self.register_buffer("obs_mean", torch.as_tensor(normalization.mean, dtype=torch.float32))
                self.register_buffer("obs_std", torch.as_tensor(normalization.std, dtype=torch.float32))
                self.clip_obs = normalization.clip

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            p = self.policy
            if self.normalize:
                obs = torch.clamp((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
            if kind == "actor_critic":
                # ActorCriticPolicy.get_distribution(...).mode()
                features = BaseModel.extract_features(p, obs, p.pi_features_extractor)
                action = p.action_net(p.mlp_extractor.forward_actor(features))
                if isinstance(p.action_dist, StateDependentNoiseDistribution) and p.action_dist.bijector is not None:
                    action = torch.tanh(action)
            elif kind == "sac":
                # SquashedDiagGaussian / gSDE mode: tanh of the (possibly clipped) mean.
                a = p.actor
                action = torch.tanh(a.mu(a.latent_pi(a.extract_features(obs, a.features_extractor))))
            else:
                a = p.actor
                action = a.mu(a.extract_features(obs, a.features_extractor))  # ends in tanh
            if self.squash:
                return self.low + 0.5 * (action + 1.0) * (self.high - self.low)
            return torch.clamp(action, self.low, self.high)

    return DeterministicActor().eval()


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Silence the exporter's known, harmless chatter (not errors)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    # torch.onnx logs one warning per optional torchvision operator it cannot register.
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            # torch.export's own pytree code trips its deprecation of LeafSpec (torch 2.13).
            warnings.filterwarnings("ignore", message=r".*LeafSpec.*", category=FutureWarning)
            yield
    finally:
        logger.setLevel(level)


def _to_onnx(module: Any, obs_dim: int, opset: int) -> Any:
    """The ONNX ModelProto of ``module`` with a dynamic batch axis."""
    import torch

    # torch.onnx.export defaults to the dynamo (torch.export) exporter since torch 2.9;
    # the TorchScript one is deprecated. dynamic_shapes makes axis 0 a symbol "batch".
    with _quiet_exporter(), torch.no_grad():
        program = torch.onnx.export(
            module, (torch.zeros(2, obs_dim),), None, dynamo=True, input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME], dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
            opset_version=opset, external_data=False, optimize=True, verbose=False,
        )
    return program.model_proto


def _check_observations(model: Any, normalization: policies.ObsNormalization | None, n: int) -> np.ndarray:
    """``n`` float32 observations spread over the observation space, for verification."""
    space = model.observation_space
    rng = np.random.default_rng(0)
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    finite = np.isfinite(low) & np.isfinite(high)
    if normalization is not None:
        # Two standard deviations either side reaches VecNormalize's clipping now and then.
        centre, spread = normalization.mean, 2 * normalization.std
    else:
        centre, spread = np.zeros_like(low), np.ones_like(low)
    obs = centre + spread * rng.standard_normal((n, len(low)))
    obs[:, finite] = rng.uniform(low[finite], high[finite], (n, int(finite.sum())))
    return obs.astype(np.float32)


# --- the export --------------------------------------------------------------------------


@dataclass
class ExportResult:
    """What :func:`export_policy` wrote.

    Attributes:
        onnx_path: the ONNX model.
        json_path: its description (the contents are ``metadata``).
        metadata: the description as a dict.
        max_abs_diff: the largest difference between onnxruntime's actions and
            ``model.predict``'s on the verification observations, action units.
    """

    onnx_path: Path
    json_path: Path
    metadata: dict[str, Any]
    max_abs_diff: float


def export_policy(
    policy: str | Path,
    out: str | Path,
    *,
    algo: str | None = None,
    vecnormalize: str | Path | Any | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    opset: int = DEFAULT_OPSET,
    trusted: bool = False,
) -> ExportResult:
    """Export the policy network of a saved model to ``out`` (.onnx) and ``out`` .json.

    Args:
        policy: ``"default"`` (the shipped policy of ``env_id``, else of
            ``fourws/CropRowNav-v0``), a shipped policy name, a ``model.zip`` or a run directory.
        out: the ONNX file to write; must end in ``.onnx``; the JSON goes beside it.
        algo: one of :data:`fourws.rl.training.ALGOS`; default from run.json, else
            detected from the model file.
        vecnormalize: VecNormalize statistics (a pickled file or the object) to fold
            in; default the ``vecnormalize.pkl`` / ``vec_normalize.pkl`` beside the model.
        env_id: the environment the policy drives; default from run.json, else
            ``fourws/CropRowNav-v0``.
        env_kwargs: environment options; default from run.json, else none.
        opset: ONNX opset (default :data:`DEFAULT_OPSET`).
        trusted: allow unpickling: a model archive that cannot be rebuilt from its
            plain data, and VecNormalize ``.pkl`` statistics (which are always pickles).
            Only for files you made or trust (docs/deployment.md, threat model).

    Returns:
        The written paths, the description and the verification result.

    Raises:
        FileNotFoundError: the policy or the statistics file does not exist.
        ValueError: bad output path, unknown algorithm, unreadable model, a model that
            does not fit the environment, or an unsupported policy.
        UntrustedFileError: loading would unpickle a file and ``trusted`` is False.
        ImportError: the export extra is missing.
        RuntimeError: the exported graph disagrees with ``model.predict``.
    """
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"the output must be an .onnx file, got {out}")
    if not isinstance(opset, int) or not 18 <= opset <= 23:
        raise ValueError(f"opset must be an int in 18..23, got {opset!r}")
    source = policies.resolve(policy, env_id or "fourws/CropRowNav-v0")
    if source.kind != "sb3" or source.path is None:
        raise ConfigError(f"{policy!r} is not a stable-baselines3 model: POLICY is 'default', a shipped policy name "
                          f"{policies.shipped_names()}, a model.zip or a run directory")
    model_path = source.path
    if algo is not None and algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r} for {model_path}: one of {ALGOS} (pass --algo)")
    check_writable_dir(out.parent if str(out.parent) else Path("."), "output directory")
    _require_export_dependencies()
    import onnx
    import onnxscript
    import stable_baselines3
    import torch

    meta, meta_path = source.run, source.run_path
    algo = algo or source.algo
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r} for {model_path}: one of {ALGOS} (pass --algo)")
    options_from = "argument" if env_id is not None or env_kwargs is not None else (
        "run metadata" if meta_path is not None else "default")
    env_id = env_id or meta.get("env_id") or "fourws/CropRowNav-v0"
    env_kwargs = dict(env_kwargs if env_kwargs is not None else meta.get("env_kwargs", {}))

    if vecnormalize is None and source.shipped is None:
        vecnormalize = policies.find_vecnormalize(model_path)
    vecnormalize_file = Path(vecnormalize) if isinstance(vecnormalize, (str, Path)) else None
    normalization = (policies.ObsNormalization.from_vecnormalize(vecnormalize, trusted=trusted)
                     if vecnormalize is not None else policies.obs_normalization(source, trusted=trusted))

    model = policies.load_model(source, algo, trusted=trusted)
    obs_space, act_space = model.observation_space, model.action_space
    if not isinstance(act_space, gymnasium.spaces.Box) or not isinstance(obs_space, gymnasium.spaces.Box):
        raise ValueError(f"only Box observation and action spaces can be exported, the model has "
                         f"{obs_space} -> {act_space}")
    obs_dim, act_dim = int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))
    if normalization is not None and normalization.mean.shape != (obs_dim,):
        raise ValueError(f"VecNormalize statistics have shape {normalization.mean.shape}, the model observes "
                         f"({obs_dim},)")
    layout = observation_layout(env_id, env_kwargs, obs_dim)
    layout_dim = sum(b["size"] for b in layout)
    if layout_dim != obs_dim:
        raise ValueError(f"the model observes {obs_dim} values, but {env_id} with options {env_kwargs} has "
                         f"{layout_dim}: give the environment it was trained on (--env, --env-kwargs)")

    module = _actor_module(model, normalization)
    proto = _to_onnx(module, obs_dim, opset)
    onnx.checker.check_model(proto, full_check=True)
    json_path = out.with_suffix(".json")
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(proto, out)
    try:
        def io(name: str, dim: int) -> dict[str, Any]:
            return {"name": name, "dtype": "float32", "shape": ["batch", dim]}

        source: dict[str, Any] = {  # type: ignore[no-redef]
            "spec": str(policy), "file": model_path.name, "sha256": _sha256(model_path),
            "policy_class": type(model.policy).__name__, "run_metadata": meta_path.name if meta_path else None,
            "timesteps": meta.get("timesteps"), "seed": meta.get("seed"),
            "vecnormalize": None if normalization is None else {
                "file": vecnormalize_file.name if vecnormalize_file else None,
                "sha256": _sha256(vecnormalize_file) if vecnormalize_file else None},
            "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
                         "onnx": onnx.__version__, "onnxscript": onnxscript.__version__},
        }
        metadata: dict[str, Any] = {
            "format": FORMAT,
            "algo": algo,
            "fourws_version": fourws.__version__,
            "opset": opset,
            "source": source,
            "env": {"id": env_id, "options": env_kwargs, "options_from": options_from},
            "onnx": {
                "file": out.name, "sha256": _sha256(out), "opset": opset, "ir_version": int(proto.ir_version),
                "exporter": f"torch.onnx.export(dynamo=True), torch {torch.__version__}",
                "inputs": [io(INPUT_NAME, obs_dim)], "outputs": [io(OUTPUT_NAME, act_dim)],
            },
            "observation": {
                "dim": obs_dim, "dtype": "float32",
                "low": _bounds(obs_space.low), "high": _bounds(obs_space.high),
                "normalization": None if normalization is None else {
                    "folded_into_graph": True, "formula": "clip((obs - mean) / sqrt(var + epsilon), -clip, clip)",
                    "mean": normalization.mean.tolist(), "var": normalization.var.tolist(),
                    "epsilon": normalization.epsilon, "clip": normalization.clip},
                "layout": layout,
            },
            "action": {
                "dim": act_dim, "dtype": "float32",
                "low": _bounds(act_space.low), "high": _bounds(act_space.high),
                "deterministic": ("model.predict(obs, deterministic=True): " + (
                    "the squashed action rescaled from [-1, 1] to [low, high]" if model.policy.squash_output
                    else "the Gaussian mean clipped to [low, high]")),
                **action_description(env_id, env_kwargs),
            },
        }
        json_path.write_text(json.dumps(metadata, indent=2) + "\n")

        # The deployed artefact is checked against the reference it replaces, through the
        # same runtime class a robot uses; a disagreement is an error, not a warning.
        obs = _check_observations(model, normalization, VERIFY_SAMPLES)
        reference_input = normalization(obs) if normalization is not None else obs
        reference = model.predict(reference_input, deterministic=True)[0].reshape(len(obs), act_dim)
        runtime = OnnxPolicy(out, json_path)
        diff = float(np.abs(runtime(obs) - reference).max())
        diff = max(diff, float(np.abs(runtime(obs[:1]) - reference[:1]).max()))
        if not diff <= VERIFY_TOLERANCE:
            raise RuntimeError(f"the exported graph disagrees with model.predict by {diff:.3g} (> {VERIFY_TOLERANCE}); "
                               f"{out} is not fit to deploy")
        metadata["verification"] = {
            "observations": VERIFY_SAMPLES, "reference": "model.predict(obs, deterministic=True)",
            "max_abs_diff": diff, "tolerance": VERIFY_TOLERANCE,
        }
        json_path.write_text(json.dumps(metadata, indent=2) + "\n")
    except BaseException:
        # Leave nothing behind that a deployment script could pick up.
        out.unlink(missing_ok=True)
        json_path.unlink(missing_ok=True)
        raise
    return ExportResult(onnx_path=out, json_path=json_path, metadata=metadata, max_abs_diff=diff)
