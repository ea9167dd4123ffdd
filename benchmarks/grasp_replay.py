"""What the grasp- and obstruction-aware rules would do, replayed on recorded base rollouts. (the code:
``lerobot_bgr_tools.studies.grasp_replay``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.grasp_replay import main

if __name__ == "__main__":
    main()
