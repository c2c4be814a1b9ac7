"""Print the simulator physics figures quoted in docs/simulator-physics.md.

    nice .venv/bin/python benchmarks/simulator_physics.py

Render timings (median of repeated calls on one core), the mirror-size check, the spot's distance
exponent, the phone's hole by distance and the spot against yaw, for the paper's field S2.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import numpy as np

from capture.simulate import (
    SubjectPose,
    build_eye_scene,
    eye_positions_world,
    head_rotation,
    measure_spot,
    render_eye,
    selfie_phone_pose,
)
from protocols import load_protocol

PAPER = load_protocol("paper")
LIGHT = np.array(PAPER.field_spec("S2").highlight.corners_world_m())
HEIGHT_M = float(np.mean(PAPER.subject_heights_m))


def scene(z_m: float, yaw: float = 0.0, side: str = "left", phone: bool = True):
    pose = SubjectPose(0.0, z_m, HEIGHT_M, yaw, 0.0)
    phone = selfie_phone_pose(pose, target_world_m=LIGHT.mean(axis=0))  # as in a take
    sc = build_eye_scene(pose, phone, LIGHT, side, head_rotation(yaw, 0.0))
    return sc if phone else dataclasses.replace(sc, phone_corners_world_m=None)


def timed_ms(fn, repeats: int = 15) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


def both_eyes(z_m: float, yaw: float = 0.0, phone: bool = True) -> tuple[float, float]:
    ms = [measure_spot(scene(z_m, yaw, side, phone), 256, 14.0, 2) for side in ("left", "right")]
    spot = float(np.mean([m.spot_area_mm2 for m in ms]))
    hole = float(np.mean([m.hole_area_mm2 for m in ms]))
    return spot, hole


def main() -> None:
    sc = scene(2.15)
    for size, ss in ((256, 1), (256, 2), (128, 2)):
        print(
            f"render_eye {size} px, {ss}x{ss} spp: {timed_ms(lambda size=size, ss=ss: render_eye(sc, size, 14.0, ss)):.1f} ms"
        )
    print(f"measure_spot 128 px, 2x2 spp: {timed_ms(lambda: measure_spot(sc, 128, 14.0, 2)):.1f} ms")

    apex = np.array([0.0, 1.4, 2.0])
    window = np.array([[-0.65, 0.8, 0.0], [0.65, 0.8, 0.0], [0.65, 2.0, 0.0], [-0.65, 2.0, 0.0]])
    frontal = dataclasses.replace(
        sc,
        eye_R_world=np.eye(3),
        apex_world_m=apex,
        camera_world_m=apex - [0, 0, 0.35],
        highlight_corners_world_m=window,
        phone_corners_world_m=None,
        camera_forward_world=None,
    )
    r = render_eye(frontal, 256, 14.0, 1)
    ys, xs = np.nonzero(r.spot_mask > 0.5)
    print(
        f"1.3 x 1.2 m window at 2 m, 256 px / 14 mm: {np.ptp(xs) + 1} x {np.ptp(ys) + 1} px (h f / d: 46.4 x 42.8)"
    )

    distances = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]
    rows = [both_eyes(d) for d in distances]
    seen = [s for s, _ in rows]
    whole = [s + h for s, h in rows]
    for d, s, w in zip(distances, seen, whole):
        print(f"z = {d:.1f} m: spot {s:6.2f} mm2, without the phone {w:6.2f} mm2, hole {1 - s / w:5.1%}")
    for name, areas in (("without the phone", whole), ("visible spot", seen)):
        slope = np.polyfit(np.log(distances), np.log(areas), 1)[0]
        print(f"area ~ D^{slope:.2f} ({name}, 1-4 m)")

    yaws = list(range(0, 61, 5))
    bare = [both_eyes(2.15, y, phone=False)[0] for y in yaws]
    print("spot without the phone at z = 2.15 m by yaw (mm2):")
    print("  " + "  ".join(f"{y}:{a:.2f}" for y, a in zip(yaws, bare)))
    eyes = eye_positions_world(SubjectPose(0.0, 2.15, HEIGHT_M, 0, 0))
    print(f"(eyes at height {eyes['left'][1]:.3f} m, subject height {HEIGHT_M} m)")


if __name__ == "__main__":
    main()
