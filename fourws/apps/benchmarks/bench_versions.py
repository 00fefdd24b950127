"""What a CropRowNav-v1 (-v2, -v3) step costs against a CropRowNav-v0 step (target: at most 1.5x).

CPU time of this process per step (``time.process_time``), single env and native vector
env, v0, v1, v2 and v3 measured alternately in the same process so that machine load drifts
hit them alike; the ratios are the figures. Actions come from the PD follower, so the
steps include the resets real episodes cause (v1 ends more episodes early, on crop
contact, and so resets more often).
"""

import time

import gymnasium as gym

import fourws  # noqa: F401
from fourws.envs.spec import get_spec
from fourws.rl.controllers import WaypointPD

V0 = "fourws/CropRowNav-v0"
NEWER = ("fourws/CropRowNav-v1", "fourws/CropRowNav-v2", "fourws/CropRowNav-v3")


def _cost(env_id: str, n: int, steps: int) -> float:
    """CPU seconds per env-step of ``n`` robots (n = 0: the single env) over ``steps`` steps."""
    spec = get_spec(env_id)
    if n == 0:
        env = gym.make(env_id).unwrapped
        pd = WaypointPD(env.config)  # type: ignore[attr-defined]
        obs, _ = env.reset(seed=0)
        t0 = time.process_time()
        for _ in range(steps):
            obs, _, term, trunc, _ = env.step(pd(obs)[0])
            if term or trunc:
                obs, _ = env.reset()
                pd.reset()
        return (time.process_time() - t0) / steps
    venv = spec.make_vector(n)
    pd = WaypointPD(venv.config)
    obs, _ = venv.reset(seed=0)
    t0 = time.process_time()
    for _ in range(steps):
        obs, *_ = venv.step(pd(obs))
    return (time.process_time() - t0) / (steps * n)


def run(quick: bool = False) -> list[dict]:
    rows = []
    for n, steps in ((0, 1000 if quick else 5000), (256, 50 if quick else 300)):
        cost: dict[str, list[float]] = {env_id: [] for env_id in (V0, *NEWER)}
        for _ in range(1 if quick else 3):
            for env_id in cost:
                cost[env_id].append(_cost(env_id, n, steps))
        label = "single env" if n == 0 else f"vector env N={n}"
        for env_id, times in cost.items():
            version = env_id.rsplit("-", 1)[1]
            rows.append({"name": f"{label}: {version} CPU time per env-step", "value": 1e6 * min(times), "unit": "us",
                         "target": "-"})
        for env_id in NEWER:
            version = env_id.rsplit("-", 1)[1]
            rows.append({"name": f"{label}: {version} / v0", "value": float(min(cost[env_id]) / min(cost[V0])),
                         "unit": "x", "target": "<= 1.5"})
    return rows
