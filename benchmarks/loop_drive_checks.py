"""The measurements behind docs/loop.md's driver and test-drive explanations.

1. The student car's line follower: the CVA's centre finder on Cam-VNN (1 ms) with the fixed digital gain
   of :class:`tinydrive.car.drive.FleetDrive`, against the expert's own centre on Cam-CVA, both against
   the map's true centre: 16 cars x 2,000 frames, expert driving, initial and deployment environments.
2. Where the expert's centre lies while it drives the initial session (what the 40 px safety override was
   chosen from): percentiles of |centre - image centre|, 32 cars x 4,000 frames.
3. The deployment environment's light over a long drive: the share of frames under the venue's floor
   (20 DN/ms) and under 15 DN/ms after 10, 50, 100 and 200 s (16 cars).

Usage: python benchmarks/loop_drive_checks.py
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tinydrive.car.drive import ExpertDrive, FleetDrive
from tinydrive.loop.schedule import LoopSchedule
from tinydrive.sim.world import VectorWorld


def _centre_errors(environment, cars: int = 16, frames: int = 2000) -> None:
    world_config = replace(environment.world(), student_exposure_ms=1.0)
    world = VectorWorld(cars, world_config, seed=5)
    drive = ExpertDrive(world)
    step = drive.reset()
    follower = FleetDrive(world, lambda lines: np.zeros((len(lines), 7), np.int8))  # only its gain and finder
    follower._calibrate()
    expert_err, student_err = [], []
    for _ in range(frames):
        _, centre = follower.follower.update(follower._gained(step.frame.student))
        expert_err.append(step.expert_centre_px - step.frame.true_centre_px)
        student_err.append(centre - step.frame.true_centre_px)
        step = drive.step()
    for name, err in (("expert (Cam-CVA)", expert_err), ("student camera, gained", student_err)):
        e = np.abs(np.asarray(err))
        print(f"  {name:<24} no centre {100 * np.isnan(e).mean():5.1f} %   median error "
              f"{np.nanmedian(e):.2f} px   p95 {np.nanpercentile(e, 95):.2f} px")


def main() -> int:
    schedule = LoopSchedule()
    for name, environment in (("initial", schedule.initial), ("deployment", schedule.deployment)):
        print(f"1. centre finders, {name} environment (16 cars x 2,000 frames)")
        _centre_errors(environment)
    world = VectorWorld(32, replace(schedule.initial.world(), student_exposure_ms=1.0), seed=7)
    drive = ExpertDrive(world)
    step = drive.reset()
    offsets = []
    for _ in range(4000):
        offsets.append(np.abs(step.expert_centre_px - world.config.camera.centre_px))
        step = drive.step()
    offsets = np.asarray(offsets)
    print("2. expert's |centre - image centre| driving the initial session: p50 / p90 / p99 / p99.9 = "
          + " / ".join(f"{np.nanpercentile(offsets, p):.1f}" for p in (50, 90, 99, 99.9)) + " px")
    config = replace(schedule.deployment.world(), student_exposure_ms=1.0)
    world = VectorWorld(16, config, seed=0)
    light = []
    for i in range(40000):
        frame = world.step()
        if i % 20 == 0:
            light.append(frame.light_dn_per_ms.copy())
    light = np.asarray(light)
    lo = config.scene.light_dn_per_ms[0]
    print(f"3. deployment light (range {config.scene.light_dn_per_ms} DN/ms, 16 cars):")
    for steps in (2000, 10000, 20000, 40000):
        sub = light[:steps // 20]
        print(f"  first {steps * world.config.vehicle.dt_s:5.0f} s: under {lo:.0f} DN/ms {100 * (sub < lo).mean():5.1f} %,"
              f" under 15 DN/ms {100 * (sub < 15).mean():5.1f} %, median {np.median(sub):.1f} DN/ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
