"""Generates the sample rod cloud used by the README's first command.

The cloud imitates what the depth camera sees of the rod: points on the
*visible half of the surface* of a rod of diameter 10 mm whose centreline is
a spatial arc of radius 0.16 m sweeping 150 degrees, with 2 mm depth noise
along the camera rays. The arc is placed as in the paper's initial state
(robot base frame W): centre about (-0.207, 0.444, -0.178) m, plane normal
about (0.067, 0.998, -0.012). Everything is seeded, so the committed file is
reproducible:

    python examples/make_sample_cloud.py            # writes the default file
    drake-shapeservo fit examples/data/arc_cloud.npy --tube-radius 0.005

Points are stored as float32 (about 24 kB for 2000 points); LoadPointCloud
returns them as float64.
"""

import argparse
from pathlib import Path

import numpy as np

_DEFAULT_OUTPUT = Path(__file__).resolve().parent / "data" / "arc_cloud.npy"

# Ground truth, frame W (metres).
RADIUS = 0.16
CENTER = np.array([-0.207, 0.444, -0.178])
NORMAL = np.array([0.067, 0.998, -0.012])
SWEEP = np.deg2rad(150.0)
ROD_RADIUS = 0.005
DEPTH_NOISE = 0.002
# Camera position in W: in front of the arc plane, 0.6 m along the normal
# and a little off-axis, looking at the arc.
CAMERA_OFFSET = np.array([0.10, 0.60, 0.15])


def MakeSampleCloud(
    *, num_points: int = 2000, seed: int = 0, outlier_fraction: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Returns (points (N, 3), y_true (7,)) for the sample rod.

    Args:
        num_points: number of rod surface points N.
        seed: seed of the noise and sampling.
        outlier_fraction: fraction of the points replaced by uniform clutter
            in the arc's bounding box (0 for the committed sample).
    """
    rng = np.random.default_rng(seed)
    n = NORMAL / np.linalg.norm(NORMAL)
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p_WCam = CENTER + CAMERA_OFFSET

    chunks = []
    count = 0
    while count < num_points:
        m = 2 * num_points
        t = rng.uniform(-0.5 * SWEEP, 0.5 * SWEEP, size=m) - 0.5 * np.pi
        phi = rng.uniform(0.0, 2.0 * np.pi, size=m)
        radial = np.cos(t)[:, None] * u + np.sin(t)[:, None] * v
        centreline = CENTER + RADIUS * radial
        # Outward surface normal of the tube at angle phi around the
        # centreline (in the plane spanned by the radial direction and n).
        outward = np.cos(phi)[:, None] * radial + np.sin(phi)[:, None] * n
        surface = centreline + ROD_RADIUS * outward
        visible = np.einsum("ij,ij->i", outward, p_WCam - surface) > 0.0
        chunks.append(surface[visible])
        count += int(np.count_nonzero(visible))
    points = np.concatenate(chunks)[:num_points]

    # Depth noise along the camera rays.
    ray = points - p_WCam
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    points = points + rng.normal(0.0, DEPTH_NOISE, size=(num_points, 1)) * ray

    num_outliers = int(round(outlier_fraction * num_points))
    if num_outliers:
        low, high = points.min(axis=0), points.max(axis=0)
        index = rng.choice(num_points, size=num_outliers, replace=False)
        points[index] = rng.uniform(low, high, size=(num_outliers, 3))

    y_true = np.concatenate([[RADIUS], CENTER, n])
    return points, y_true


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=_DEFAULT_OUTPUT)
    parser.add_argument("--num-points", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--outlier-fraction", type=float, default=0.0)
    args = parser.parse_args()
    points, y_true = MakeSampleCloud(
        num_points=args.num_points,
        seed=args.seed,
        outlier_fraction=args.outlier_fraction,
    )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    np.save(args.output, points.astype(np.float32), allow_pickle=False)
    print(f"wrote {len(points)} points to {args.output}")
    print("true y = [r, p_C, n] =", np.array2string(y_true, precision=4))


if __name__ == "__main__":
    main()
