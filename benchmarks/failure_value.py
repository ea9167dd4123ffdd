"""Does a failure-aware value head (``--policy.learn_from_failures``) catch failures sooner, sparing successes? (the
code: ``lerobot_bgr_tools.studies.failure_value``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.failure_value import main

if __name__ == "__main__":
    main()
