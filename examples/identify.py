"""Reproduces the paper's identification experiment (Table 1 and figure).

Usage: python examples/identify.py [SCENARIO] [OUTPUT_DIR]

Fits arcs to the simulated rod in four configurations and writes
identification.png, table1.md and table1.json (default output/identify).
"""

import sys

from drake_shapeservo.experiments.identify import (
    FormatTable1,
    RunIdentification,
)
from drake_shapeservo.scenario import LoadScenario


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else None
    output = sys.argv[2] if len(sys.argv) > 2 else "output/identify"
    scenario = LoadScenario(name)
    result = RunIdentification(scenario, output_dir=output)
    print(FormatTable1(result["cases"], markdown=False))
    print("wrote", ", ".join(result["output_files"]))


if __name__ == "__main__":
    main()
