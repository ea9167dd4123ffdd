"""Pair variants from different ``benchmarks/ablation.py`` runs by start state: success, the start states only one of
each pair solved, and the exact sign test on those. (the code: ``lerobot_bgr_tools.studies.pair_results``;
``--help`` lists the flags)."""

from lerobot_bgr_tools.studies.pair_results import main

if __name__ == "__main__":
    main()
