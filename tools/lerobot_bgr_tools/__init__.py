"""The tools around the method: demo collection, calibration, evaluation, the benchmark, reports and the
``lerobot-bgr`` console script.

They sit above the layers they use (the method in :mod:`lerobot_bgr`, the tasks in :mod:`lerobot_bgr_envs`, the
LeRobot policy types in :mod:`lerobot_policy_bgr`) and call each other through public functions; each
subcommand of ``lerobot-bgr`` is a thin parser over one of them. Importing this package, or building any
subcommand's parser, imports neither torch nor LeRobot: a tool imports them when it runs.
"""
