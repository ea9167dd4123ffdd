"""The paper's comparison end to end with the CPU-sized preset: ``python examples/benchmark_quick.py [OUT]``.

CaddyGrasp and SimObjectLift with state-only policies.

A thin wrapper over ``lerobot-bgr benchmark --preset quick --output OUT`` (see its --help for presets).
"""

import sys

from lerobot_bgr_tools.cli import main

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "outputs/benchmark_quick"
    sys.exit(main(["benchmark", "--preset", "quick", "--output", out]))
