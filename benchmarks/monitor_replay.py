"""Which monitor settings spare the base's successes, and what they cost in detection: replayed on recorded traces.
(the code: ``lerobot_bgr_tools.studies.monitor_replay``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.monitor_replay import main

if __name__ == "__main__":
    main()
