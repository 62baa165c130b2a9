"""Real camera backends: `kinect.k4a` (Azure Kinect through pyk4a, optional) and `camera.uvc` (any colour camera
or a video file through OpenCV). The simulated `kinect.sim` is drivers.sim.camera; the interface is
drivers.base.Camera; the target's ArUco marker layout is drivers.camera.markers."""
