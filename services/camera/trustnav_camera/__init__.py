"""Real camera sources for trustnav: device frames in, RgbdFrames on camera/rgbd out.

The conversion (convert.py), the camera mount (mount.py) and the clock mapping (clock.py) are pure;
realsense.py is the thin adapter around pyrealsense2, cli.py the service.
"""
