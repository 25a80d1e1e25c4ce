"""Depth-cloud processing speed on a realistic 848x480 frame.

A D415-like camera (drake_shapeservo.sim.camera defaults) 0.6 m from a rod arc
(r = 0.15 m, rod radius 5 mm, 140 degrees) over a table, the rod rendered
analytically (dense surface samples z-buffered into the image), the table
ray-cast exactly, plus 1 % dropped pixels and a few flying pixels.

Prints ms/frame (median of repeated runs, excluding rendering) of:
- baseline: Drake's DepthImageToPointCloud (full frame) + PointCloud.Crop,
- DepthCloudProcessor's pipeline (RodCloudExtractor.Extract), default
  parameters and a few variants,
- the ArcEstimator's fit on the processor's output (FitArc with the tube);
- on a frame of paper_bend rendered by the simulated station (arm, gripper,
  clamp and rod in view), the pipeline with paper_bend's box, and with no
  box: the automatic crop and the self filter (docs/design.md 6).

Run: /tmp/venv/bin/python benchmarks/cloud_benchmark.py
"""

import time

import numpy as np
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, DepthImageToPointCloud
from pydrake.systems.sensors import ImageDepth32F

from drake_shapeservo.perception.arc_fit import FitArc
from drake_shapeservo.perception.cloud_processing import (
    PinholeIntrinsics,
    RodCloudExtractor,
    SplatPointsToDepth,
)
from drake_shapeservo.scenario.camera import (
    CameraPoseLookingAt,
    DepthCameraConfig,
)
from drake_shapeservo.scenario.perception import (
    CloudFilterParams,
    PerceptionConfig,
)
from drake_shapeservo.sim.camera import CameraIntrinsicsFromConfig

R, RHO = 0.15, 0.005
P_C = np.array([0.4, 0.0, 0.3])
N = np.array([0.0, 1.0, 0.0])
PHI = (np.radians(200.0), np.radians(340.0))
BOX = (np.array([0.2, -0.05, 0.1]), np.array([0.6, 0.05, 0.35]))


def _Frame(K, X_WC, rng):
    n_phi, n_psi = 3000, 64
    phi = np.repeat(np.linspace(*PHI, n_phi), n_psi)
    psi = np.tile(np.linspace(0, 2 * np.pi, n_psi, endpoint=False), n_phi)
    d = np.column_stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)])
    rod = (
        P_C
        + R * d
        + RHO * (np.cos(psi)[:, None] * d + np.sin(psi)[:, None] * N)
    )
    u, v = np.meshgrid(np.arange(K.width), np.arange(K.height))
    ray = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], -1)
    with np.errstate(divide="ignore"):
        z = (0.0 - X_WC.translation()[2]) / (ray @ X_WC.rotation().matrix()[2])
    table = np.where(z > 0, z, 0.0)
    depth = SplatPointsToDepth(rod, K, X_WC, background=table)
    depth[rng.random(depth.shape) < 0.01] = 0.0
    flying = rng.integers(0, depth.size, 300)
    depth.reshape(-1)[flying] = rng.uniform(0.4, 0.8, 300)
    return depth


def _Time(fn, repeats=50):
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def main():
    config = DepthCameraConfig()
    info = CameraIntrinsicsFromConfig(config)
    K = PinholeIntrinsics.FromCameraInfo(info)
    X_WC = CameraPoseLookingAt([0.4, -0.6, 0.25], [0.4, 0.0, 0.2])
    X_WG = RigidTransform([9.0, 9.0, 9.0])
    depth = _Frame(K, X_WC, np.random.default_rng(0))
    print(f"frame {K.width}x{K.height}, {np.count_nonzero(depth)} valid px")

    drake = DepthImageToPointCloud(info, fields=BaseField.kXYZs)
    dctx = drake.CreateDefaultContext()
    image = ImageDepth32F(K.width, K.height)
    image.mutable_data[:, :, 0] = depth
    drake.depth_image_input_port().FixValue(dctx, image)
    drake.camera_pose_input_port().FixValue(dctx, X_WC)
    lo, hi = BOX[0].astype(np.float32), BOX[1].astype(np.float32)

    def Baseline():
        dctx.SetTime(dctx.get_time() + 1.0)  # invalidate the cache
        cloud = drake.point_cloud_output_port().Eval(dctx)
        return cloud.Crop(lo, hi)

    t_base, cropped = _Time(Baseline, repeats=10)
    print(
        f"baseline DepthImageToPointCloud + Crop: {t_base:7.2f} ms "
        f"({cropped.size()} points)"
    )
    p_WF = P_C + R * np.array([np.cos(PHI[0]), 0, np.sin(PHI[0])])
    variants = {
        "default": CloudFilterParams(),
        "no outlier removal": CloudFilterParams(outlier_method="none"),
        "radius outliers": CloudFilterParams(outlier_method="radius"),
        "with cluster pruning": CloudFilterParams(cluster_radius=0.012),
        "voxel 3 mm, no cap": CloudFilterParams(voxel_size=0.003, max_points=0),
        "paper-like 200 pts": CloudFilterParams(max_points=200),
    }
    results = {}
    for name, params in variants.items():
        config = PerceptionConfig(
            box_min=list(BOX[0]), box_max=list(BOX[1]), filters=params
        )
        ex = RodCloudExtractor(K, config, p_WF=p_WF)
        t, pts = _Time(lambda ex=ex: ex.Extract(depth, X_WC, X_WG))
        results[name] = pts
        print(
            f"processor [{name:>20}]: {t:7.2f} ms ({len(pts)} points, "
            f"{t_base / t:5.1f}x faster than baseline)"
        )
    for name in ("default", "paper-like 200 pts"):
        pts = results[name]
        t, fit = _Time(
            lambda pts=pts: FitArc(pts, tube_radius=RHO, normal_hint=N)
        )
        warm = FitArc(pts, tube_radius=RHO, normal_hint=N)
        t_w, fit_w = _Time(
            lambda pts=pts, warm=warm: FitArc(
                pts, tube_radius=RHO, normal_hint=N, initial=warm
            )
        )
        print(
            f"FitArc on [{name:>20}]: cold {t:6.2f} ms ({fit.iterations} it), "
            f"warm {t_w:6.2f} ms ({fit_w.iterations} it); "
            f"r err {abs(fit.radius - R) * 1e3:.2f} mm, "
            f"C err {np.linalg.norm(fit.center - P_C) * 1e3:.2f} mm"
        )


def StationFrames():
    """paper_bend's own frame at q_taught: its box against the automatic
    crop with the self filter (no perception block)."""
    import dataclasses as dc

    from drake_shapeservo.scenario import LoadScenario
    from drake_shapeservo.sim.station import MakeSimulatedStation
    from drake_shapeservo.targets.shapes import MakeRodCloudExtractor

    given = LoadScenario("paper_bend")
    q = np.asarray(given.target.q_taught)
    auto = dc.replace(
        given,
        perception=PerceptionConfig(),
        robot=dc.replace(given.robot, q0=list(q)),
    )
    station, parts = MakeSimulatedStation(auto)
    context = station.CreateDefaultContext()
    noise = station.GetSubsystemByName("camera0_noise")
    image = noise.get_output_port().Eval(noise.GetMyContextFromRoot(context))
    depth = np.asarray(image.data).squeeze()
    X_WC = station.GetOutputPort("camera0.X_WC").Eval(context)
    for name, scenario in (("paper_bend box", given), ("automatic", auto)):
        ex = MakeRodCloudExtractor(scenario)
        t, pts = _Time(lambda ex=ex: ex.Extract(depth, X_WC, parts.X_WE0, q))
        cropped = ex.CroppedPoints(depth, X_WC, parts.X_WE0)
        print(
            f"station frame [{name:>15}]: {t:7.2f} ms ({len(cropped)} "
            f"cropped, {len(pts)} points; self filter "
            f"{'on' if ex.robot is not None else 'off'})"
        )
        if ex.robot is not None:
            t_self, _ = _Time(
                lambda ex=ex, pts=cropped: ex.robot.InsideRobot(pts, q)
            )
            print(f"  of which the self filter: {t_self:7.2f} ms")


if __name__ == "__main__":
    main()
    StationFrames()
