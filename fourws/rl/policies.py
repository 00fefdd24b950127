"""The one policy loader of fourws: every command (eval, demo, export, track-row, compare-skid, sweep) uses it.

A policy *spec* is one of

* ``"default"``: the shipped policy of the environment, its spec's
  :attr:`fourws.envs.spec.EnvSpec.default_policy` (``ppo_croprownav`` for
  ``CropRowNav-v0``, ``ppo_rowtracking`` for ``RowTracking-v0``);
* a shipped policy name (:func:`shipped_names`), e.g. ``"ppo_rowtracking"``;
* a run directory written by ``fourws train`` (its ``model.zip`` and ``run.json``);
* a stable-baselines3 ``model.zip`` (its algorithm read from ``run.json`` beside it, else
  detected from the archive);
* an exported ``.onnx`` (run with onnxruntime, :class:`fourws.rl.onnx_policy.OnnxPolicy`);
* ``"pd"`` (:class:`fourws.rl.controllers.WaypointPD`) or ``"heuristic"`` (:class:`SignHeuristic`)
  for every ``CropRowNav`` version, ``"p"`` (proportional steering on the image offset)
  for every ``RowTracking`` version, ``"random"`` (uniform actions, seeded) for all: the
  baselines an environment accepts are its spec's :attr:`fourws.envs.spec.EnvSpec.baselines`.

:func:`resolve` turns a spec into a :class:`PolicySource`: the file, the run's
``run.json`` (so evaluation builds the environment the run was trained on: its env id and
options), the algorithm. :func:`load_model` loads a model file, :func:`make_policy` a
batched ``obs (N, D) -> actions (N, 1)`` callable.

**Safe loading.** A stable-baselines3 archive holds cloudpickled objects (spaces,
schedules, classes) and torch pickles. Unpickling runs whatever code the file says, so by
default nothing is unpickled: :func:`load_model` reads only the archive's plain-JSON
entries (the policy's class module, its keyword arguments, the spaces' shapes and
bounds), builds the policy network with stable-baselines3, and loads the weights with
``torch.load(weights_only=True)``, which refuses anything but tensors. An archive that
cannot be rebuilt this way (custom policy classes or feature extractors) is refused with
:class:`fourws.sim.validation.UntrustedFileError` unless ``trusted=True`` (``--trust``),
which uses stable-baselines3's own, unpickling, loader. Shipped policies are checked
against the SHA-256 recorded in their JSON. See docs/deployment.md (threat model).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import pickle  # unpickles only with trusted=True: in _trusted_load and ObsNormalization.from_vecnormalize
import re
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from fourws.envs.spec import SPECS, get_spec
from fourws.rl.constants import ALGOS, VECNORMALIZE_FILES
from fourws.sim.validation import ConfigError, UntrustedFileError, check_int, import_extra

__all__ = [
    "BASELINE_NAMES",
    "ObsNormalization",
    "PolicySource",
    "SafeModel",
    "SignHeuristic",
    "detect_algo",
    "find_vecnormalize",
    "obs_normalization",
    "load_model",
    "make_policy",
    "read_archive_data",
    "read_run_json",
    "resolve",
    "sb3_class",
    "sha256_file",
    "shipped_names",
    "shipped_policy_path",
]

Policy = Callable[[np.ndarray], np.ndarray]

BASELINE_NAMES: tuple[str, ...] = ("pd", "heuristic", "random", "p")
"""Every policy that needs no file; which of them an environment accepts is its spec's ``baselines``."""

TRUST_HINT = "pass --trust (trusted=True) only if you made this file or trust its source"


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _policies_dir() -> Path:
    return Path(str(files("fourws.policies")))


def shipped_policy_path(name: str = "ppo_croprownav") -> Path:
    """Path of a policy shipped inside the package (``fourws/policies/NAME.zip``)."""
    return _policies_dir() / f"{name}.zip"


def shipped_names() -> list[str]:
    """The names of the shipped policies."""
    return sorted(p.stem for p in _policies_dir().glob("*.zip"))


def read_run_json(path: Path) -> dict[str, Any]:
    """A ``run.json`` (or a shipped policy's JSON) as a dict; :class:`ConfigError` if it is not a JSON object."""
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} is not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise ConfigError(f"{path} must hold a JSON object")
    return meta


@dataclass
class PolicySource:
    """What a policy spec names.

    Attributes:
        spec: the spec as given.
        kind: ``"sb3"`` (a stable-baselines3 archive), ``"onnx"``, or a baseline name
            (``"pd"``, ``"heuristic"``, ``"random"``, ``"p"``).
        path: the model file (None for baselines).
        run: the run's metadata (``run.json``, or the ``run`` section of a shipped
            policy's JSON); empty if there is none.
        run_path: the file ``run`` came from.
        shipped: the name of the shipped policy, if it is one (its hash was checked).
    """

    spec: str
    kind: str
    path: Path | None = None
    run: dict[str, Any] = field(default_factory=dict)
    run_path: Path | None = None
    shipped: str | None = None

    @property
    def env_id(self) -> str | None:
        """The environment the run was trained on (None if not recorded)."""
        env_id = self.run.get("env_id")
        return env_id if isinstance(env_id, str) else None

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The environment options the run was trained with (empty if not recorded)."""
        kwargs = self.run.get("env_kwargs")
        return dict(kwargs) if isinstance(kwargs, dict) else {}

    @property
    def algo(self) -> str | None:
        """The algorithm from the run's metadata, else detected from the archive (None: unknown)."""
        algo = self.run.get("algo")
        if algo is not None:
            if algo not in ALGOS:
                raise ConfigError(f"unknown algo {algo!r} in {self.run_path}: one of {', '.join(ALGOS)} (pass --algo)")
            return algo
        if self.kind == "sb3" and self.path is not None:
            return detect_algo(self.path)
        return None


def _run_metadata(model_path: Path) -> tuple[dict[str, Any], Path | None]:
    run_json = model_path.with_name("run.json")
    if run_json.is_file():
        return read_run_json(run_json), run_json
    shipped_json = model_path.with_suffix(".json")
    if shipped_json.is_file() and model_path.parent == _policies_dir():
        meta = read_run_json(shipped_json)
        run = meta.get("run")
        return (dict(run) if isinstance(run, dict) else {}), shipped_json
    return {}, None


def _verify_shipped(path: Path) -> dict[str, Any]:
    """The shipped policy's JSON, after checking the zip against the SHA-256 it records."""
    meta_path = path.with_suffix(".json")
    meta = read_run_json(meta_path) if meta_path.is_file() else {}
    recorded = meta.get("sha256")
    if recorded is not None and recorded != sha256_file(path):
        raise UntrustedFileError(f"shipped policy {path} does not match the SHA-256 recorded in {meta_path.name}: "
                                 "the package is damaged or was modified; reinstall fourws")
    return meta


def resolve(spec: str | Path, env_id: str = "fourws/CropRowNav-v0") -> PolicySource:
    """The :class:`PolicySource` a spec names (see the module docstring); ``env_id`` picks ``"default"``.

    Raises:
        ValueError: ``env_id`` is not a fourws environment.
        FileNotFoundError: the spec is a path that does not exist, a run directory
            without ``model.zip``, or no known name.
        UntrustedFileError: a shipped policy does not match its recorded hash.
        ConfigError: the run's ``run.json`` is not valid JSON.
    """
    text = str(spec)
    if text in BASELINE_NAMES:
        return PolicySource(text, text)
    path = Path(text).expanduser()
    if path.is_dir():
        model = path / "model.zip"
        if not model.is_file():
            raise FileNotFoundError(f"no model.zip in run directory {path}")
        run, run_path = _run_metadata(model)
        return PolicySource(text, "sb3", model, run, run_path)
    if path.is_file():
        if path.suffix == ".onnx":
            return PolicySource(text, "onnx", path)
        shipped = path.stem if path.parent == _policies_dir() and path.suffix == ".zip" else None
        if shipped is not None:
            _verify_shipped(path)
        run, run_path = _run_metadata(path)
        return PolicySource(text, "sb3", path, run, run_path, shipped)
    if path.suffix or "/" in text or "\\" in text:
        raise FileNotFoundError(f"no policy file at {path}")
    env = get_spec(env_id)
    name = env.default_policy if text == "default" else text
    if name.isidentifier() and shipped_policy_path(name).is_file():
        path = shipped_policy_path(name)
        meta = _verify_shipped(path)
        run = meta.get("run") if isinstance(meta.get("run"), dict) else {}  # type: ignore[assignment]
        return PolicySource(text, "sb3", path, dict(run), path.with_suffix(".json"), name)
    if text == "default":
        raise FileNotFoundError(f"no policy 'default' for {env.id}: its shipped policy {name!r} is not installed; "
                                f"give a shipped policy name {shipped_names()}, a run directory, a model.zip or an "
                                f"exported .onnx")
    raise FileNotFoundError(
        f"no policy {text!r}: give 'default', a shipped policy name {shipped_names()}, a run directory, "
        f"a model.zip or an exported .onnx"
        + (f", or one of {', '.join(map(repr, env.baselines))}" if env.baselines else ""))


# --- reading stable-baselines3 archives without unpickling ------------------------------------


def read_archive_data(path: Path) -> dict[str, Any]:
    """The ``data`` JSON of a stable-baselines3 archive, as plain JSON (nothing is unpickled).

    Raises:
        ConfigError: the file is not a zip archive with a JSON ``data`` entry.
    """
    try:
        with zipfile.ZipFile(path) as z:
            raw = z.read("data")
    except (zipfile.BadZipFile, KeyError, OSError, EOFError, ValueError) as exc:
        raise ConfigError(f"{path} is not a readable stable-baselines3 model (a zip archive with a 'data' "
                          f"entry): {exc or type(exc).__name__}") from exc
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path} is not a readable stable-baselines3 model: its 'data' entry is not JSON") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path} is not a readable stable-baselines3 model: its 'data' entry is not a JSON object")
    return data


def detect_algo(path: Path, data: dict[str, Any] | None = None) -> str | None:
    """The algorithm of a saved model from its ``data`` entry (read as JSON, not unpickled).

    None if the policy class is not one of stable-baselines3's.
    """
    data = read_archive_data(path) if data is None else data
    policy_class = data.get("policy_class")
    module = str(policy_class.get("__module__", "")) if isinstance(policy_class, dict) else ""
    for algo in ("sac", "td3"):
        if module.startswith(f"stable_baselines3.{algo}."):
            return algo
    if module.startswith("stable_baselines3.common."):
        # PPO and A2C share ActorCriticPolicy; only PPO saves a clip range.
        return "ppo" if "clip_range" in data else "a2c"
    return None


_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus", "Mish", "Identity")
# Keyword arguments of the policy that only matter for training.
_TRAINING_ONLY = {"optimizer_class", "optimizer_kwargs"}
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^[-+]?inf$|^nan$")


def _parse_array(text: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A numpy array from its ``str()`` (which is what the archive's readable attributes keep)."""
    if isinstance(text, list):
        values = [float(v) for v in np.ravel(text)]
    elif isinstance(text, (int, float)):
        values = [float(text)] * int(np.prod(shape))
    elif isinstance(text, str) and "..." not in text:
        tokens = text.replace("[", " ").replace("]", " ").split()
        if not all(_NUMBER.match(t) for t in tokens):
            raise ValueError(f"cannot read {what} {text!r}")
        values = [float(t) for t in tokens]
        if len(values) == 1:
            values = values * int(np.prod(shape))
    else:
        raise ValueError(f"cannot read {what} {text!r}")
    if len(values) != int(np.prod(shape)):
        raise ValueError(f"{what} has {len(values)} values, expected shape {shape}")
    return np.array(values, dtype=np.float64).reshape(shape)


def _box_from_data(entry: Any, what: str) -> Any:
    """A gymnasium Box from the readable attributes of a serialised space in ``data``."""
    import gymnasium

    if not isinstance(entry, dict):
        raise ValueError(f"the {what} is not recorded")
    kind = str(entry.get(":type:", ""))
    if "gymnasium.spaces.box.Box" not in kind:
        raise ConfigError(f"the model's {what} is {kind.removeprefix('<class ').rstrip('>')}: only Box observation "
                          "and action spaces are supported")
    shape = entry.get("_shape")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s > 0 for s in shape):
        raise ValueError(f"the {what} has no readable shape")
    shape = tuple(shape)
    dtype = np.dtype(str(entry.get("dtype", "float32")))
    if dtype.kind != "f":
        raise ValueError(f"the {what} has dtype {dtype}, expected floats")
    low = _parse_array(entry.get("low"), shape, f"{what} low")
    high = _parse_array(entry.get("high"), shape, f"{what} high")
    return gymnasium.spaces.Box(low.astype(dtype), high.astype(dtype), shape, dtype)


def _policy_kwargs(data: dict[str, Any]) -> dict[str, Any]:
    """The policy's keyword arguments from their plain-JSON form in ``data``."""
    kwargs = data.get("policy_kwargs", {})
    if kwargs is None:
        return {}
    if not isinstance(kwargs, dict):
        raise ValueError("policy_kwargs is not a JSON object")
    out: dict[str, Any] = {}
    for key, value in kwargs.items():
        if key in (":type:", ":serialized:") or key in _TRAINING_ONLY:
            continue
        if key == "activation_fn":
            m = re.fullmatch(r"<class 'torch\.nn\.modules\.activation\.(\w+)'>", str(value))
            if not m or m.group(1) not in _ACTIVATIONS:
                raise ValueError(f"activation_fn {value!r} is not a torch.nn activation")
            import torch

            out[key] = getattr(torch.nn, m.group(1))
        elif isinstance(value, str) and value.startswith("<"):
            raise ValueError(f"policy_kwargs[{key!r}] is a Python object ({value})")
        else:
            out[key] = value
    return out


class SafeModel:
    """A stable-baselines3 policy rebuilt from an archive without unpickling (:func:`load_model`).

    Stands in for the model where fourws needs one: ``predict`` (the same as the
    model's), ``policy``, ``observation_space``, ``action_space``.
    """

    def __init__(self, algo: str, policy: Any, path: Path) -> None:
        self.algo = algo
        self.policy = policy
        self.path = path
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """As ``BaseAlgorithm.predict``."""
        return self.policy.predict(observation, state, episode_start, deterministic)

    def __repr__(self) -> str:
        return f"SafeModel({self.algo!r}, {type(self.policy).__name__}, {str(self.path)!r})"


def _safe_load(path: Path, algo: str, data: dict[str, Any]) -> SafeModel:
    torch = import_extra("torch", "rl", "loading a trained policy")
    import_extra("stable_baselines3", "rl", "loading a trained policy")
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    expected = {"ppo": ("stable_baselines3.common.policies", ActorCriticPolicy),
                "a2c": ("stable_baselines3.common.policies", ActorCriticPolicy),
                "sac": ("stable_baselines3.sac.policies", SACPolicy),
                "td3": ("stable_baselines3.td3.policies", TD3Policy)}[algo]
    policy_class = data.get("policy_class")
    module = policy_class.get("__module__") if isinstance(policy_class, dict) else None
    if module != expected[0]:
        raise ValueError(f"its policy class is from {module!r}, not stable-baselines3's {algo.upper()} MlpPolicy")
    obs_space = _box_from_data(data.get("observation_space"), "observation space")
    act_space = _box_from_data(data.get("action_space"), "action space")
    if len(obs_space.shape) != 1:
        raise ValueError(f"its observation space has shape {obs_space.shape}, not a flat vector")
    kwargs = _policy_kwargs(data)
    if algo in ("ppo", "a2c"):
        kwargs.setdefault("use_sde", bool(data.get("use_sde", False)))
    try:
        policy = expected[1](obs_space, act_space, lambda _: 0.0, **kwargs)
    except TypeError as exc:
        raise ValueError(f"its policy_kwargs do not fit {expected[1].__name__}: {exc}") from exc
    try:
        with zipfile.ZipFile(path) as z:
            raw = z.read("policy.pth")
    except KeyError as exc:
        raise ConfigError(f"{path} is not a readable stable-baselines3 model: it has no policy.pth") from exc
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of files it then refuses
            warnings.simplefilter("ignore", UserWarning)
            state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises UnpicklingError and RuntimeError here
        raise ValueError(f"its policy.pth is not a plain tensor file ({type(exc).__name__})") from exc
    try:
        policy.load_state_dict(state)
    except Exception as exc:
        raise ValueError(f"its weights do not fit {expected[1].__name__} with {kwargs}: {exc}") from exc
    policy.set_training_mode(False)
    return SafeModel(algo, policy, path)


@dataclass(frozen=True)
class ObsNormalization:
    """VecNormalize's observation normalisation: ``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``.

    Attributes:
        mean: (obs_dim,) running mean, observation units.
        var: (obs_dim,) running variance, observation units squared.
        epsilon: added to ``var`` before the square root.
        clip: normalised observations are clipped to [-clip, clip].
    """

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip: float

    @classmethod
    def from_vecnormalize(cls, vecnormalize: Any, trusted: bool = False) -> ObsNormalization | None:
        """From a VecNormalize (object or pickled file); None if it does not normalise observations.

        A file is a pickle, which can run code when loaded: it is refused with
        :class:`fourws.sim.validation.UntrustedFileError` unless ``trusted``.
        """
        if isinstance(vecnormalize, (str, Path)):
            path = Path(vecnormalize)
            if not path.is_file():
                raise FileNotFoundError(f"no VecNormalize statistics at {path}")
            if not trusted:
                raise UntrustedFileError(f"{path} holds pickled VecNormalize statistics; unpickling can run code "
                                         f"from the file: {TRUST_HINT}")
            # VecNormalize.save pickles the wrapper; loading needs no environment.
            try:
                with open(path, "rb") as f:
                    vecnormalize = pickle.load(f)
            except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
                raise ValueError(f"{path} is not a saved VecNormalize: {exc}") from exc
        if not hasattr(vecnormalize, "obs_rms") or not hasattr(vecnormalize, "clip_obs"):
            raise ValueError(f"expected a stable-baselines3 VecNormalize, got {type(vecnormalize).__name__}")
        if not vecnormalize.norm_obs:
            return None
        if isinstance(vecnormalize.obs_rms, dict):
            raise ValueError("VecNormalize of dict observations cannot be exported; flat Box observations only")
        return cls(mean=np.asarray(vecnormalize.obs_rms.mean, dtype=np.float64),
                   var=np.asarray(vecnormalize.obs_rms.var, dtype=np.float64),
                   epsilon=float(vecnormalize.epsilon), clip=float(vecnormalize.clip_obs))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data (a shipped policy keeps its statistics this way, not as a pickle)."""
        return {"mean": self.mean.tolist(), "var": self.var.tolist(), "epsilon": self.epsilon, "clip": self.clip}

    @classmethod
    def from_dict(cls, data: Any) -> ObsNormalization:
        """From :meth:`to_dict`'s data; :class:`ConfigError` if it is not that."""
        try:
            mean, var = np.asarray(data["mean"], dtype=np.float64), np.asarray(data["var"], dtype=np.float64)
            out = cls(mean=mean, var=var, epsilon=float(data["epsilon"]), clip=float(data["clip"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"bad observation normalisation data: {exc}") from None
        if mean.ndim != 1 or mean.shape != var.shape or not (np.isfinite(mean).all() and (var >= 0).all()):
            raise ConfigError("bad observation normalisation data: mean and var must be finite vectors of one length")
        return out

    @property
    def std(self) -> np.ndarray:
        """(obs_dim,) the divisor ``sqrt(var + epsilon)``."""
        return np.sqrt(self.var + self.epsilon)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Normalise as VecNormalize.normalize_obs does (float64 arithmetic, float32 result)."""
        return np.clip((obs - self.mean) / self.std, -self.clip, self.clip).astype(np.float32)


def obs_normalization(source: PolicySource, trusted: bool = False) -> ObsNormalization | None:
    """The observation normalisation a model was trained with, or None.

    A shipped policy keeps it as plain data in its JSON (``obs_normalization``); a run
    keeps VecNormalize's pickle beside the model, which is refused without ``trusted``
    (:class:`fourws.sim.validation.UntrustedFileError`), never silently left out.
    """
    if source.shipped is not None:
        data = _verify_shipped(source.path).get("obs_normalization")  # type: ignore[arg-type]
        return ObsNormalization.from_dict(data) if data is not None else None
    stats = find_vecnormalize(source.path)  # type: ignore[arg-type]
    return ObsNormalization.from_vecnormalize(stats, trusted=trusted) if stats is not None else None


def find_vecnormalize(model_path: Path) -> Path | None:
    """The VecNormalize statistics saved beside a model (:data:`fourws.rl.constants.VECNORMALIZE_FILES`), or None."""
    found = [model_path.with_name(n) for n in VECNORMALIZE_FILES if model_path.with_name(n).is_file()]
    if len(found) > 1:
        raise ValueError(f"both {found[0].name} and {found[1].name} are beside {model_path}; "
                         "pass the one to use with --vecnormalize")
    return found[0] if found else None



def load_model(spec: str | Path | PolicySource, algo: str | None = None, *, trusted: bool = False,
               env_id: str = "fourws/CropRowNav-v0") -> Any:
    """Load a stable-baselines3 model: a :class:`SafeModel`, or with ``trusted`` the algorithm's own object.

    Args:
        spec: ``"default"``, a shipped name, a run directory or a ``model.zip`` (or a
            resolved :class:`PolicySource`).
        algo: one of :data:`fourws.rl.constants.ALGOS`; default from ``run.json``, else
            detected from the archive.
        trusted: allow unpickling (stable-baselines3's loader): only for files you trust.
        env_id: the environment whose shipped policy ``"default"`` names.

    Raises:
        FileNotFoundError: no model at ``spec``.
        ConfigError: the file is not a readable stable-baselines3 model, or the
            algorithm is unknown.
        UntrustedFileError: the model can only be loaded by unpickling and ``trusted`` is False.
        MissingExtraError: torch or stable-baselines3 is not installed (the ``rl`` extra).
    """
    source = spec if isinstance(spec, PolicySource) else resolve(spec, env_id)
    if source.kind != "sb3" or source.path is None:
        raise ConfigError(f"{source.spec!r} is not a stable-baselines3 model (a run directory, model.zip or "
                          "shipped policy name)")
    path = source.path
    data = read_archive_data(path)
    algo = algo or source.algo or detect_algo(path, data)
    if algo not in ALGOS:
        raise ConfigError(f"cannot tell the algorithm of {path} (not a stable-baselines3 {'/'.join(ALGOS)} model "
                          f"and no run.json): pass --algo" + ("" if algo is None else f", got {algo!r}"))
    try:
        return _safe_load(path, algo, data)
    except ConfigError:
        raise
    except ValueError as exc:
        if not trusted:
            raise UntrustedFileError(f"{path} cannot be loaded without unpickling ({exc}); unpickling can run "
                                     f"code from the file: {TRUST_HINT}") from exc
    return _trusted_load(path, algo)


def sb3_class(algo: str, purpose: str) -> Any:
    """The stable-baselines3 class of ``algo`` (one of :data:`fourws.rl.constants.ALGOS`).

    Raises:
        MissingExtraError: stable-baselines3 is not installed; ``purpose`` says what needed it.
    """
    sb3 = import_extra("stable_baselines3", "rl", purpose)
    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3, "a2c": sb3.A2C}[algo]


def _trusted_load(path: Path, algo: str) -> Any:
    """stable-baselines3's own loader (unpickles the archive): only for trusted files."""
    cls = sb3_class(algo, "loading a trained policy")
    custom = {"buffer_size": 1} if algo in ("sac", "td3") else None
    try:
        return cls.load(path, device="cpu", custom_objects=custom)
    except (zipfile.BadZipFile, KeyError, ValueError, RuntimeError, EOFError, AttributeError, TypeError,
            pickle.UnpicklingError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"{path} is not a readable stable-baselines3 {algo.upper()} model: {first}") from exc


# --- policies that need no file -----------------------------------------------------------


class SignHeuristic:
    """A bang-bang baseline for ``CropRowNav-v0`` that reads the observation's mode one-hot.

    * symmetric 4WS: action 0 (straight on; the steering rule picks the direction);
    * lateral movement: full speed towards the waypoint's side (sign of its body-frame y);
    * zero turn: full yaw rate towards the row direction (heading folded to the nearest
      row direction).

    Args:
        config: the environment's config (observation layout); default: ``env_id``'s defaults.
        env_id: the navigation environment whose observation blocks are read (its spec's).
    """

    def __init__(self, config: Any = None, env_id: str = "fourws/CropRowNav-v0") -> None:
        env = get_spec(env_id)
        self.config = config if config is not None else env.make_config()
        self._s: dict[str, slice] = {}
        i = 0
        for block in env.obs_blocks(self.config):
            self._s[block.name] = slice(i, i + block.size)
            i += block.size

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 1) in {-1, 0, 1} for observations (N, obs_size) or (obs_size,)."""
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        s = self._s
        mode = np.argmax(obs[:, s["mode"]], axis=1)  # 0 symmetric, 1 zero turn, 2 lateral
        heading = np.arctan2(obs[:, s["robot_heading"]][:, 1], obs[:, s["robot_heading"]][:, 0])
        fold = np.mod(heading + math.pi / 2, math.pi) - math.pi / 2
        lateral = np.sign(obs[:, s["waypoint_body"]][:, 1])
        zero = -np.sign(fold)
        a = np.where(mode == 0, 0.0, np.where(mode == 1, zero, lateral))
        return a[:, None].astype(np.float32)


def _baseline(name: str, config: Any, env_id: str, seed: int = 0) -> tuple[Policy, Callable[[], None]]:
    allowed = get_spec(env_id).baselines
    if name not in allowed:
        fits = [e for e, s in SPECS.items() if name in s.baselines]
        raise ConfigError(f"policy {name!r} is not for {env_id}; its baselines are {', '.join(map(repr, allowed))}"
                          + (f" ({name!r} is for {', '.join(fits)})" if fits else ""))
    if name == "pd":
        from fourws.rl.controllers import WaypointPD

        pd = WaypointPD(config)
        return pd, pd.reset
    if name == "heuristic":
        h = SignHeuristic(config, env_id)
        return h, h.reset
    if name == "p":
        # Proportional steering on the signed image offset (observation 0).
        return (lambda obs: np.clip(-2.0 * np.atleast_2d(obs)[:, :1], -1, 1).astype(np.float32)), (lambda: None)
    # One stream for the whole evaluation, not one per episode group: reseeding at every
    # reset would repeat the same actions in every group.
    check_int("seed", seed, low=0)
    rng = np.random.default_rng(seed)
    return (lambda obs: rng.uniform(-1, 1, (len(np.atleast_2d(obs)), 1)).astype(np.float32)), (lambda: None)


def make_policy(spec: str | Path | PolicySource, config: Any = None, *, trusted: bool = False,
                env_id: str = "fourws/CropRowNav-v0", seed: int = 0) -> tuple[Policy, Callable[[], None]]:
    """A batched policy ``obs (N, D) -> actions (N, 1)`` and its per-episode reset.

    Args:
        spec: a policy spec (module docstring) or a resolved :class:`PolicySource`.
        config: the environment's config (for ``"pd"`` and ``"heuristic"``).
        trusted: allow unpickling a model archive (:func:`load_model`).
        env_id: the environment the policy drives (picks ``"default"`` and the baselines,
            its spec's ``default_policy`` and ``baselines``).
        seed: seed of the ``"random"`` baseline's generator (a non-negative int), so that
            an evaluation of it is reproducible; the other policies are deterministic.

    Raises:
        FileNotFoundError: no model or exported policy at ``spec``.
        ConfigError: the file is not a readable model or export, or a baseline of another environment.
        UntrustedFileError: the model needs unpickling and ``trusted`` is False.
        MissingExtraError: the extra a model needs (``rl``; onnxruntime for ``.onnx``) is missing.
    """
    source = spec if isinstance(spec, PolicySource) else resolve(spec, env_id)
    if source.kind == "onnx":
        from fourws.rl.onnx_policy import OnnxPolicy

        policy = OnnxPolicy(source.path)  # type: ignore[arg-type]
        return policy, (lambda: None)
    if source.kind != "sb3":
        return _baseline(source.kind, config, env_id, seed)
    model = load_model(source, trusted=trusted, env_id=env_id)
    normalise = obs_normalization(source, trusted=trusted)
    if normalise is not None:
        return (lambda obs: model.predict(normalise(obs), deterministic=True)[0]), (lambda: None)
    return (lambda obs: model.predict(obs, deterministic=True)[0]), (lambda: None)
