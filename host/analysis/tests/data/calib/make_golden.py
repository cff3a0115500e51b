#!/usr/bin/env python3
"""Writes the calibration fixtures of tests/it/calib_layouts.rs and their golden projections.

Run once (pip install opencv-python-headless numpy); the outputs are committed. Each
fixture is a calibration file in one layout the field writes (ROS 1 / ROS 2 CameraInfo as
echoed, camera_calibration ost.yaml, OpenCV FileStorage written by cv2.FileStorage, a
Kalibr camchain), and <fixture>.csv holds points in the camera frame and the pixels
OpenCV's projectPoints / fisheye.projectPoints gives for them.
"""
import os

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
rng = np.random.default_rng(7)


def points(w, h, fx, fy, cx, cy, n=60, fov_scale=0.9):
    """Points whose pinhole image falls inside the frame (and a little beyond the corners
    for the wide lenses), at 0.5 to 8 m."""
    u = rng.uniform(-0.05 * w, 1.05 * w, n) if fov_scale > 1 else rng.uniform(0, w, n)
    v = rng.uniform(-0.05 * h, 1.05 * h, n) if fov_scale > 1 else rng.uniform(0, h, n)
    z = rng.uniform(0.5, 8.0, n)
    x = (u - cx) / fx * z * fov_scale
    y = (v - cy) / fy * z * fov_scale
    return np.stack([x, y, z], axis=1)


def project(pts, k, d, fisheye):
    rvec = np.zeros(3)
    tvec = np.zeros(3)
    if fisheye:
        uv, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, k, d)
    else:
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), rvec, tvec, k, d)
    return uv.reshape(-1, 2)


def write_csv(name, pts, uv):
    with open(os.path.join(HERE, name + ".csv"), "w") as f:
        f.write("x_m,y_m,z_m,u_px,v_px\n")
        for p, q in zip(pts, uv):
            f.write("%.17g,%.17g,%.17g,%.17g,%.17g\n" % (p[0], p[1], p[2], q[0], q[1]))


def kmat(fx, fy, cx, cy):
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def flat(a):
    return ", ".join("%.17g" % v for v in np.asarray(a).ravel())


def block(a, indent=""):
    return "".join("%s- %.17g\n" % (indent, v) for v in np.asarray(a).ravel())


# 1. ROS 1 `rostopic echo -n 1 /camera/camera_info`: rational_polynomial (RealSense, Azure Kinect).
w, h, fx, fy, cx, cy = 640, 480, 604.2, 603.8, 321.7, 242.3
d = np.array([0.42, -2.71, 0.0009, -0.0004, 1.61, 0.31, -2.53, 1.54])
k = kmat(fx, fy, cx, cy)
p = np.array([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0]])
with open(os.path.join(HERE, "ros1_camera_info.yaml"), "w") as f:
    f.write("header: \n  seq: 1841\n  stamp: \n    secs: 1718000000\n    nsecs: 123456789\n  frame_id: \"camera_color_optical_frame\"\n")
    f.write("height: %d\nwidth: %d\ndistortion_model: \"rational_polynomial\"\n" % (h, w))
    f.write("D: [%s]\nK: [%s]\nR: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\nP: [%s]\n" % (flat(d), flat(k), flat(p)))
    f.write("binning_x: 0\nbinning_y: 0\nroi: \n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n  do_rectify: False\n---\n")
pts = points(w, h, fx, fy, cx, cy)
write_csv("ros1_camera_info", pts, project(pts, k, d, False))

# 2. ROS 2 `ros2 topic echo /camera_info`: lowercase keys, block lists, plumb_bob, two messages.
w, h, fx, fy, cx, cy = 382, 288, 380.4, 381.1, 190.2, 143.9
d = np.array([-0.21, 0.12, 0.001, -0.0005, -0.02])
k = kmat(fx, fy, cx, cy)
p = np.array([[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0]])
msg = "header:\n  stamp:\n    sec: 1718000000\n    nanosec: 5000\n  frame_id: thermal_optical\n"
msg += "height: %d\nwidth: %d\ndistortion_model: plumb_bob\nd:\n%sk:\n%sr:\n%sp:\n%s" % (
    h, w, block(d), block(k), block(np.eye(3)), block(p))
msg += "binning_x: 0\nbinning_y: 0\nroi:\n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n  do_rectify: false\n---\n"
with open(os.path.join(HERE, "ros2_camera_info.yaml"), "w") as f:
    f.write(msg + msg.replace("nanosec: 5000", "nanosec: 40005000"))
pts = points(w, h, fx, fy, cx, cy)
write_csv("ros2_camera_info", pts, project(pts, k, d, False))

# 3. camera_calibration's ost.yaml.
w, h, fx, fy, cx, cy = 1280, 720, 912.5, 911.9, 641.3, 358.8
d = np.array([0.081, -0.173, 0.0012, 0.0008, 0.0])
k = kmat(fx, fy, cx, cy)
with open(os.path.join(HERE, "ost.yaml"), "w") as f:
    f.write("image_width: %d\nimage_height: %d\ncamera_name: narrow_stereo\n" % (w, h))
    f.write("camera_matrix:\n  rows: 3\n  cols: 3\n  data: [%s]\n" % flat(k))
    f.write("distortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [%s]\n" % flat(d))
    f.write("rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n")
    f.write("projection_matrix:\n  rows: 3\n  cols: 4\n  data: [%s, 0, 0, %s, 0, 0, 0, 1, 0]\n" % (flat(k[0]), flat(k[1])))
pts = points(w, h, fx, fy, cx, cy)
write_csv("ost", pts, project(pts, k, d, False))


def filestorage(name, entries):
    fs = cv2.FileStorage(os.path.join(HERE, name + ".yaml"), cv2.FILE_STORAGE_WRITE)
    for key, val in entries:
        fs.write(key, val)
    fs.release()


# 4. OpenCV FileStorage, calibrateCamera's names (camera_matrix, distortion_coefficients), rational.
w, h, fx, fy, cx, cy = 640, 512, 512.3, 512.9, 318.1, 257.4
d = np.array([[1.92, 0.61, -0.0011, 0.0007, 0.013, 2.31, 1.12, 0.09]])
k = kmat(fx, fy, cx, cy)
filestorage("opencv_camera_matrix", [("image_width", w), ("image_height", h), ("camera_matrix", k),
                                     ("distortion_model", "rational_polynomial"), ("distortion_coefficients", d)])
pts = points(w, h, fx, fy, cx, cy)
write_csv("opencv_camera_matrix", pts, project(pts, k, d, False))

# 5. OpenCV FileStorage with cameraMatrix / dist_coeffs (4 coefficients: plumb_bob without k3).
w, h, fx, fy, cx, cy = 320, 240, 265.2, 265.0, 160.9, 119.3
d = np.array([[-0.31, 0.09, 0.0021, -0.0013]])
k = kmat(fx, fy, cx, cy)
filestorage("opencv_cameraMatrix", [("image_width", w), ("image_height", h), ("cameraMatrix", k), ("dist_coeffs", d)])
pts = points(w, h, fx, fy, cx, cy)
write_csv("opencv_cameraMatrix", pts, project(pts, k, d, False))

# 6. OpenCV FileStorage from cv2.fisheye.calibrate: K, D and the model named.
w, h, fx, fy, cx, cy = 1024, 768, 285.7, 285.9, 511.2, 384.6
d = np.array([[-0.0123, 0.0451, -0.0432, 0.0117]])
k = kmat(fx, fy, cx, cy)
filestorage("opencv_fisheye_K_D", [("image_width", w), ("image_height", h), ("K", k),
                                   ("distortion_model", "equidistant"), ("D", d)])
pts = points(w, h, fx, fy, cx, cy, fov_scale=2.5)
pts = pts[pts[:, 2] > 0]
write_csv("opencv_fisheye_K_D", pts, project(pts, k, d, True))

# 7. Kalibr camchain: cam0 pinhole-equidistant, cam1 pinhole-radtan with T_cn_cnm1.
w, h, fx, fy, cx, cy = 752, 480, 458.6, 457.3, 367.2, 248.4
d = np.array([-0.0035, 0.0241, -0.0301, 0.0119])
k = kmat(fx, fy, cx, cy)
with open(os.path.join(HERE, "kalibr_camchain.yaml"), "w") as f:
    f.write("cam0:\n  cam_overlaps: [1]\n  camera_model: pinhole\n  distortion_coeffs: [%s]\n  distortion_model: equidistant\n" % flat(d))
    f.write("  intrinsics: [%.17g, %.17g, %.17g, %.17g]\n  resolution: [%d, %d]\n  rostopic: /cam0/image_raw\n" % (fx, fy, cx, cy, w, h))
    f.write("cam1:\n  T_cn_cnm1:\n  - [0.9999, -0.0097, 0.0101, -0.1101]\n  - [0.0097, 0.9999, -0.0010, 0.0004]\n  - [-0.0101, 0.0011, 0.9999, -0.0008]\n  - [0.0, 0.0, 0.0, 1.0]\n")
    f.write("  cam_overlaps: [0]\n  camera_model: pinhole\n  distortion_coeffs: [-0.28, 0.07, 0.0002, 0.00002]\n  distortion_model: radtan\n")
    f.write("  intrinsics: [457.5, 456.1, 379.9, 255.2]\n  resolution: [752, 480]\n  rostopic: /cam1/image_raw\n")
pts = points(w, h, fx, fy, cx, cy, fov_scale=1.5)
write_csv("kalibr_camchain", pts, project(pts, k, d.reshape(1, 4), True))

print("wrote fixtures to", HERE)
