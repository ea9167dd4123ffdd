"""What ``lerobot-eval`` of a ``bgr`` checkpoint costs on one of our envs by setting (batch size, finished envs
frozen or not), each as a ratio to the first setting of the same run (the code:
``lerobot_bgr_tools.studies.eval_time``; ``--help`` lists the flags).

    python benchmarks/lerobot_eval_time.py --policy-path <bgr checkpoint> --env bgr_caddy --task test \\
        --episodes 8 --settings batch8 batch8_unfrozen --out benchmarks/results/eval_time
"""

from lerobot_bgr_tools.studies.eval_time import main

if __name__ == "__main__":
    main()
