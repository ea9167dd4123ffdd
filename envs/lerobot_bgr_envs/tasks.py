"""The task registry: every fact about a task in one place, importable without robosuite or a peer's package.

Gym registration (``lerobot_bgr_envs/__init__.py``), the LeRobot EnvConfigs (``configs.py``), demo collection
(``collect.py``), teleoperation (``teleop.py``), calibration and the benchmark (``lerobot_policy_bgr``) all read
:data:`TASKS`. Classes and functions are named as ``"module:Name"`` strings (:func:`entry_points.load_object`) so
that the table stays light.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    env_type: str  # the LeRobot env type (--env.type) and the key of TASKS
    gym_id: str  # the registered gymnasium id
    env_class: str  # "module:Class" gym entry point
    horizon: int  # max_episode_steps of the gym id and the EnvConfig's default episode_length
    env_config: str  # "module:EnvConfig class"
    geometry: str  # "module:BGR_GEOMETRY": bgr's action space / recovery overrides for this task
    make_env: str  # "module:function" (task, obs_type, image_size[, control]) -> env, for collect / teleop
    expert: str  # "module:Class" (env, rng) -> scripted expert with .act()
    max_demo_steps: int  # steps a collection attempt may take
    max_demo_length: int  # longer demos are rejected (stalls, slips), as the paper does
    teleop: bool = False  # recordable with `lerobot-bgr teleop` (robosuite input devices)


def _spec(env_type, gym_name, env_class, horizon, env_config, geometry, make_env, expert, steps, length, **kw):
    return TaskSpec(env_type, f"lerobot_bgr_envs/{gym_name}", env_class, horizon, env_config, geometry, make_env,
                    expert, steps, length, **kw)  # fmt: skip


TASKS: dict[str, TaskSpec] = {
    t.env_type: t
    for t in (
        _spec("bgr_point", "PointGoals-v0", "lerobot_bgr_envs.point:PointGoalsEnv", 150,
              "lerobot_bgr_envs.configs:BGRPointEnv", "lerobot_bgr_envs.point:BGR_GEOMETRY",
              "lerobot_bgr_envs.point:make_env", "lerobot_bgr_envs.point:PointGoalsExpert", 150, 60),
        # the paper's horizons (600 / 400); robosuite experts take 60-120 steps
        _spec("bgr_caddy", "CaddyGrasp-v0", "lerobot_bgr_envs.caddy:CaddyGraspEnv", 600,
              "lerobot_bgr_envs.configs:BGRCaddyEnv", "lerobot_bgr_envs.franka_env:BGR_GEOMETRY",
              "lerobot_bgr_envs.caddy:make_env", "lerobot_bgr_envs.experts:CaddyExpert", 250, 160, teleop=True),
        _spec("bgr_objectlift", "SimObjectLift-v0", "lerobot_bgr_envs.objectlift:SimObjectLiftEnv", 400,
              "lerobot_bgr_envs.configs:BGRObjectLiftEnv", "lerobot_bgr_envs.franka_env:BGR_GEOMETRY",
              "lerobot_bgr_envs.objectlift:make_env", "lerobot_bgr_envs.experts:ObjectLiftExpert", 250, 130,
              teleop=True),
        # other projects' envs behind our wrappers (EE-delta actions). SO-101: the peer's PickPlaceController
        # takes 45-65 steps at 10 Hz, so 200 leaves room for three retries
        _spec("bgr_so101", "SO101PickPlace-v0", "lerobot_bgr_envs.so101:SO101PickPlaceEnv", 200,
              "lerobot_bgr_envs.configs:BGRSO101Env", "lerobot_bgr_envs.so101:BGR_GEOMETRY",
              "lerobot_bgr_envs.so101:make_env", "lerobot_bgr_envs.so101:SO101Expert", 150, 100),
        # Fetch: our scripted expert takes 20-40 steps at 25 Hz; the peer's own limit (50) leaves no room to retry
        _spec("bgr_fetch", "FetchPickPlace-v0", "lerobot_bgr_envs.fetch:FetchPickPlaceEnv", 200,
              "lerobot_bgr_envs.configs:BGRFetchEnv", "lerobot_bgr_envs.fetch:BGR_GEOMETRY",
              "lerobot_bgr_envs.fetch:make_env", "lerobot_bgr_envs.fetch:FetchExpert", 150, 80),
    )
}  # fmt: skip
