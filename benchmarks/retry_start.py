"""Where do BGR's retries start, against the episode's reset state, and how do they go on from there?
(the code: ``lerobot_bgr_tools.studies.retry_start``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.retry_start import main

if __name__ == "__main__":
    main()
