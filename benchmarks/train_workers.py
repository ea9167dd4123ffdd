"""Does a DataLoader worker speed up ``lerobot-train`` on this machine? The same short base training with
``--num_workers`` 0, 1, 2, ..., timed, each against the first of the same run. (the code:
``lerobot_bgr_tools.studies.train_workers``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.train_workers import main

if __name__ == "__main__":
    main()
