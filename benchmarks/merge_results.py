"""Merge ``lerobot-bgr benchmark`` runs of one preset over disjoint tasks (e.g. ``--tasks bgr_so101`` and ``--tasks
bgr_fetch`` run apart), over the shards of one run, or over disjoint ``--model-seeds`` into one results folder:
``results.json``, ``results.md``, ``success.png``, ``trigger_times.png``, and each run's trace / grasp-point figures
copied over. (the code: ``lerobot_bgr_tools.studies.merge_results``; ``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.merge_results import main

if __name__ == "__main__":
    main()
