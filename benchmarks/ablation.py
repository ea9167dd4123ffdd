"""Variants of one method on the same trained models and matched start states, each paired with the first. (the code:
``lerobot_bgr_tools.studies.ablation``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.ablation import main

if __name__ == "__main__":
    main()
