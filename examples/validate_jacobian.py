"""Reproduces the paper's Jacobian validation (computed vs measured motion).

Usage: python examples/validate_jacobian.py [SCENARIO] [OUTPUT_DIR]

Moves the robot open loop for 6 s and compares the pose increments computed
by the exact and the paper-form Jacobian with the measured ones; writes
jacobian_validation.png and jacobian_validation.json (default
output/validate_jacobian).
"""

import sys

from drake_shapeservo.experiments.jacobian_validation import (
    AXES,
    RunJacobianValidation,
)
from drake_shapeservo.scenario import LoadScenario


def main() -> None:
    name = sys.argv[1] if len(sys.argv) > 1 else None
    output = sys.argv[2] if len(sys.argv) > 2 else "output/validate_jacobian"
    result = RunJacobianValidation(LoadScenario(name), output_dir=output)
    print("axis    sign exact  sign paper  corr exact  corr paper")
    for axis in AXES:
        e, p = result["exact"], result["paper"]
        print(
            f"{axis:6s}  {e['sign_agreement'][axis]:10.2f}  "
            f"{p['sign_agreement'][axis]:10.2f}  "
            f"{e['correlation'][axis]:10.2f}  {p['correlation'][axis]:10.2f}"
        )
    print("excited axes:", ", ".join(result["excited_axes"]))
    print("wrote", ", ".join(result["output_files"]))


if __name__ == "__main__":
    main()
