"""capture: from pixels to 3D markers (video, cameras, calibration, detection, tracking, triangulation, C3D, virtual rig)."""
