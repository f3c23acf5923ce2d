"""Simulated laser probe: profiles per second (render + line -> points in P + noise,
through the real RgbdSensor / RenderEngineVtk and the LaserProbe system) and points
per second aligned into the workpiece frame (latched X_TP per profile, normals)."""

import time

import numpy as np

from scancell import units
from scancell.diagrams import scanning as S
from scancell.diagrams.probe import LaserProbeConfig
from scancell.scanning.alignment import align_profiles
from scancell.planning.scan_paths import predefined_path


def main():
    path = predefined_path("cylinder")
    azimuth = np.unwrap(np.arctan2(path.X_TP[:, 1, 3], path.X_TP[:, 0, 3]))
    theta = units.deg_to_rad(110.0) - azimuth  # each location beside the arm
    config = LaserProbeConfig()
    parts = S.make_probe_diagram("cylinder", config)
    run = S.kinematic_scan("cylinder", path, theta, np.gradient(theta, path.dt), None, config, diagram_parts=parts)
    n = len(run.profiles)
    print(f"probe: {n} profiles ({config.line.width_px} x {config.line.height_px} px) in {run.timing['scan_s']:.2f} s "
          f"= {run.timing['profiles_per_s']:.0f} profiles/s (kinematic: set pose, render, convert, store)")
    t = time.perf_counter()
    cloud = align_profiles(run.profiles)
    dt = time.perf_counter() - t
    print(f"alignment: {len(cloud)} points in {dt * 1e3:.0f} ms = {len(cloud) / dt / 1e6:.2f} M points/s aligned")


if __name__ == "__main__":
    main()
