"""Which of the base's successes each method cut, and when (the code: ``lerobot_bgr_tools.studies.cut_successes``;
``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.cut_successes import main

if __name__ == "__main__":
    main()
