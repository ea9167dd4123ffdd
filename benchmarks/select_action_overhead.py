"""Per-step cost of the ``bgr`` policy against the bare diffusion policy, all settings in one run; ``--median-of``
pairs each setting across runs (the code: ``lerobot_bgr_tools.studies.select_action_overhead``; ``--help`` lists
the flags).

    OMP_NUM_THREADS=1 python benchmarks/select_action_overhead.py [--steps 32] [--out benchmarks/results/overhead]
"""

from lerobot_bgr_tools.studies.select_action_overhead import main

if __name__ == "__main__":
    main()
